"""Ground-truth scenes for tests and benchmarks: procedural rooms, mesh renderer, bag writer."""
