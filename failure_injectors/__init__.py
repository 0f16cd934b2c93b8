"""Failure injectors and benign variations for the MuJoCo scenes of :mod:`sim_tasks` (issue #4).

One module per mode; every injector follows the :class:`Injector` protocol (sample params from
its own rng -> rollout hooks -> check the effect). Registry::

    FAILURES   misplacement, swap, drop, missed_object, wrong_bin, order_violation
    BENIGN     distractor, camera_shift, lighting (the default), and opt-in (issue 18 item 5):
               object_color, object_size, table_texture, light_direction, camera_pose, background

==================  =============  ================  =========================================
mode                table_setting  conveyor_sorting  how
==================  =============  ================  =========================================
misplacement        yes            yes (beside bin)  plan edit: target offset (4-10 cm; 15-22 cm)
swap                fork <-> knife plastic <-> can   plan edit: exchange targets / bins
drop                yes            yes               step callback: release mid-carry
missed_object       yes            yes               plan edit: skip one pick
wrong_bin           -              yes               plan edit: the other bin
order_violation     yes            -                 plan edit: one task jumps the queue
distractor          yes            yes               model edit + step callback (moves)
camera_shift        yes            yes               model edit: camera moved and re-aimed
lighting            yes            yes               model edit: key light, tint, headlight
object_color        yes            yes               model edit: objects recoloured (opt-in)
object_size         yes            yes               model edit: objects x0.85-1.15 (opt-in)
table_texture       yes (table)    yes (belt)        model edit: builtin texture (opt-in)
light_direction     yes            yes               model edit: key light swung, cast (opt-in)
camera_pose         yes            yes               model edit: camera orbited, rolled (opt-in)
background          yes            yes               model edit: floor texture (opt-in)
==================  =============  ================  =========================================

The nominal workspace shift (±4 cm, table setting) is part of every nominal episode already.

Each injector names the entities it acts on (``Injector.affected``), the ground truth of failure
localisation (:mod:`watchdog.evaluation.localisation`): ``meta["injection"]["affected"]``, read as
:attr:`watchdog.core.episode.Episode.affected` and shown in the manifest and ``watchdog info``.
misplacement, drop, missed_object, wrong_bin: ``[obj]``; swap: both objects of the pair;
order_violation: ``[moved, before]`` (the object picked too early, the one it jumped).
Benign variations affect none (``[]``), and so do episodes read from foreign formats.

:func:`make_episode` rolls out one labelled episode (exact onset from the nominal twin, see
:mod:`failure_injectors.onset`); :func:`failure_injectors.generate.generate_dataset` builds datasets.
"""

from __future__ import annotations

from sim_tasks.mjcf import EditChain, merge_variations
from sim_tasks.outcome import ORDERED_TASKS, outcome

from .base import (
    INJECTOR_STREAM,
    BaseInjector,
    Hooks,
    InjectionError,
    Injector,
    injector_rng,
    name_code,
)
from .edits import AimShift, LightTint, MocapBody
from .onset import ALL_FIELDS, PHYSICAL_FIELDS, first_difference
from .registry import (
    BENIGN,
    DEFAULT_BENIGN,
    FAILURES,
    TASKS,
    benign_modes,
    check_modes,
    failure_modes,
    make_injector,
)
from .runner import PERCEPTIONS, get_scene, make_episode

__all__ = [
    "ALL_FIELDS",
    "BENIGN",
    "DEFAULT_BENIGN",
    "FAILURES",
    "INJECTOR_STREAM",
    "ORDERED_TASKS",
    "PERCEPTIONS",
    "PHYSICAL_FIELDS",
    "TASKS",
    "AimShift",
    "BaseInjector",
    "EditChain",
    "Hooks",
    "InjectionError",
    "Injector",
    "LightTint",
    "MocapBody",
    "benign_modes",
    "check_modes",
    "failure_modes",
    "first_difference",
    "get_scene",
    "injector_rng",
    "make_episode",
    "make_injector",
    "merge_variations",
    "name_code",
    "outcome",
]
