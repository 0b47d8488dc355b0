"""The contract every stage and plugin shares: payload types, interfaces, the registry,
errors, geometry, devices and progress reporting (docs/architecture.md)."""
