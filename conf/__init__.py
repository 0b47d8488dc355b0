"""smapkit's Hydra configs, installed as the package ``smapkit_conf`` (see smapkit.mapping.config.CONF_DIR)."""
