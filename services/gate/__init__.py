"""The gate: promotion rules (the evaluation harness, signing, publishing and the registry come
with the platform issues)."""
