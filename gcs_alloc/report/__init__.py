"""Human-facing renderings of decisions: text tables and figures (adapters: they write files)."""
