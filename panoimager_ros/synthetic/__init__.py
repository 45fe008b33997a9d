"""Ground-truth scenes for tests, the demo and benchmarks: procedural rooms, mesh renderer, writer."""
