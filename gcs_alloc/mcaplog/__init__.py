"""The MCAP log: topics and their JSON Schemas, the records, the crash-tolerant writer, the reader.

``messages`` holds the typed records of our topics and ``schema`` turns a record type into its
JSON form and its JSON Schema and checks messages with ``jsonschema``; ``topics`` is the table
(names, schemas, builders for the Foxglove messages), ``records`` the one place that turns the
allocation core's objects into the ``/alloc/input`` and ``/alloc/decision`` records and back
(bit for bit), ``writer`` wraps mcap's Writer with an explicit lifecycle and a flush policy,
``reader`` reads finished logs by index and crashed ones as a stream. This package is an
adapter: it writes files, nothing else in gcs_alloc's core does.
"""
