"""The embedded demo: the whole loop on one machine (``python -m services.demo``,
docs/DEMO.md)."""
