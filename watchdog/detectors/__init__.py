"""Stage 2, detectors: an episode (or its graph) in, a causal per-step failure score out.

:mod:`~watchdog.detectors.base` holds the contract (the :class:`~watchdog.detectors.base.Detector`
protocol, :class:`~watchdog.detectors.base.BaseDetector`, :func:`check_detector`);
:mod:`~watchdog.detectors.registry` maps names to classes, importing each family lazily so that
torch loads only for the learned ones. Families, one module each: ``tpc`` and ``tpc_time``
(paper §3.3), ``trajectory`` and ``learned`` (the baselines of C.2), ``fidel`` (visual),
``fusion``, and ``gnnt/`` (§3.2; model and detector).
"""
