"""The ``watchdog`` command: one subcommand tree, one module per verb.

The CLI is the one layer that imports both the library (``watchdog``) and the testbed
(``sim_tasks``, ``failure_injectors``): it wires simulated datasets into the evaluation.
"""

from watchdog.cli.app import main

__all__ = ["main"]
