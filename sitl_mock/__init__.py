"""Emulated MAVLink vehicles for tests and demos. Imports nothing from gcs_alloc."""
