"""Compatibility shim: the mocap gripper moved to :mod:`sim_tasks.embodiments.gripper` (issue 18).

:class:`Gripper` is the floating gripper's :class:`~sim_tasks.embodiments.base.Hand`;
:func:`yaw_of` lives in :mod:`sim_tasks.embodiments.base`.
"""

from __future__ import annotations

from .embodiments.base import yaw_of
from .embodiments.gripper import Gripper

__all__ = ["Gripper", "yaw_of"]
