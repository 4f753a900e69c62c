"""gcs-alloc: uncertainty-aware task allocation for a MAVLink drone fleet.

Layers (see README "Architecture"): ``alloc`` is the pure numeric core, ``mission`` and
``telemetry`` are sans-I/O protocol and decoding code, ``links`` and ``mcaplog`` are the adapters
to sockets and files, ``daemon`` and ``cli`` are the shell.
"""

__version__ = "0.1.0"
