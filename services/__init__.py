"""Cloud services (see services/README.md); pure modules plus thin adapters."""
