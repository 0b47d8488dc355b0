"""A mapping run: the staged pipeline and its threads, fault policy, resume, exports,
the live viewer, the run's config schema and the runner that ties them together."""
