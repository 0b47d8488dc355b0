"""Learned depth networks: the depth-completion network, SimpleRecon and SPA-MVSNet.

Modules: :mod:`.blocks` (conv blocks shared by all networks), :mod:`.completion` (the
single-view completion network), :mod:`.cost_volume` (plane and prior-guided hypotheses,
warping, metadata), :mod:`.mvs` (the MVS network), :mod:`.losses`, :mod:`.checkpoint`
(weights files), :mod:`.plugins` (the ``completer=spa``, ``mvs=simplerecon`` and ``mvs=spa``
plugins) and :mod:`.training` (what the generic training app needs from these networks).
"""
