"""The MCAP log: topics and their JSON Schemas, the crash-tolerant writer, and the reader.

``topics`` is the contract (names, schemas, builders for the Foxglove messages), ``writer`` wraps
mcap's Writer with an explicit lifecycle and a flush policy, ``reader`` reads finished logs by
index and crashed ones as a stream. This package is an adapter: it writes files, nothing else in
gcs_alloc's core does.
"""
