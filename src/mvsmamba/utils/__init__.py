"""Small helpers shared across the package: atomic file writes, folder locks, file digests, the process's memory
policy, config resolvers."""
