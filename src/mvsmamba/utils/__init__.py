"""Small helpers shared across the package: atomic file writes, folder locks, the process's memory policy, config
resolvers."""
