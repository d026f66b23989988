"""Tools: benchmarks, profilers and costs; they measure everything and nothing imports them."""
