"""STATUSTEXT for texts longer than one message: MAVLink 2's ``id`` / ``chunk_seq`` chunks.

What this is for: the daemon tells the operator's GCS why a vehicle was held or not started, in
the vehicle's own words, which rarely fit STATUSTEXT's 50 bytes. MAVLink 2 splits a longer text
into chunks of 50 bytes that share a non-zero ``id`` and count up ``chunk_seq``; the last chunk
is shorter than 50 bytes (an empty one follows a text that is an exact multiple of 50), which is
how a receiver knows the text is complete (QGroundControl and MAVProxy reassemble it). A text
that fits is one message with ``id`` 0, as before.

What it must not do: no I/O. It only builds messages.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["STATUSTEXT_BYTES", "statustext_messages"]

#: The STATUSTEXT ``text`` field's size.
STATUSTEXT_BYTES = 50


def statustext_messages(text: str, severity: int, text_id: int) -> list[mavlink2.MAVLink_statustext_message]:
    """The STATUSTEXT message(s) that carry ``text`` (UTF-8).

    ``text_id`` (1..65535) marks the chunks of one long text; it is not used for a text that fits
    in one message.

    Examples
    --------
    >>> [(m.id, m.chunk_seq, m.text) for m in statustext_messages("x" * 60, 6, 7)]
    [(7, 0, b'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx'), (7, 1, b'xxxxxxxxxx')]
    """
    data = text.encode("utf-8")
    if len(data) <= STATUSTEXT_BYTES:
        return [mavlink2.MAVLink_statustext_message(severity, data, 0, 0)]
    if not 1 <= text_id <= 0xFFFF:
        raise ValueError(f"text_id must be in 1..65535, got {text_id}")
    chunks = [data[i:i + STATUSTEXT_BYTES] for i in range(0, len(data), STATUSTEXT_BYTES)]
    if len(chunks[-1]) == STATUSTEXT_BYTES:
        chunks.append(b"")  # the receiver's "complete" sign is a short chunk
    if len(chunks) > 256:
        chunks = chunks[:255] + [b""]  # chunk_seq is a uint8: the rest is cut
    return [mavlink2.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for seq, chunk in enumerate(chunks)]
