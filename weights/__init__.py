"""smapkit's shipped network weights (installed as the package ``smapkit_weights``); see README.md here."""
