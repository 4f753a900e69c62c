"""The sans-I/O core above the protocol: what the daemon decides, with no sockets and no clock.

``engine`` decides the plan (replan, hysteresis, task done); ``policy`` holds every tunable of
the layer; the shell (``gcs_alloc.daemon``) feeds them messages and time and carries out what
they answer. Replay uses the same functions, so a logged decision is re-derived by the code
that made it.
"""
