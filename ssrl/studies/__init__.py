"""Studies: one question each, a config and a `main`; only the CLI imports them."""
