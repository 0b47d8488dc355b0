"""MVS plugins without learning: the ZNCC plane sweep and the prior pass-through."""
