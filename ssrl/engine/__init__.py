"""The run engine: the machinery every experiment runs on."""
