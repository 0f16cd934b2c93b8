"""Stage 0, shared by every stage: the episode, the graph built from it, errors, typed validation.

Nothing here imports another ``watchdog`` sub-package, ``sim_tasks`` or ``failure_injectors``
(the ``core`` layer of the import-linter contracts in ``pyproject.toml``).
"""

from watchdog.core.episode import NOMINAL, Episode, check_same_entities, forward_fill
from watchdog.core.errors import WatchdogError

__all__ = ["NOMINAL", "Episode", "WatchdogError", "check_same_entities", "forward_fill"]
