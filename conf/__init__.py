"""smapkit's Hydra configs, installed as the package ``smapkit_conf`` (see smapkit.config.CONF_DIR)."""
