"""Property: no command line and no ``--params`` value makes the CLI print a traceback.

The CLI runs in-process through ``watchdog.cli.app.main``; any exception escaping it (other than
argparse's SystemExit) would be a traceback in a shell, so it fails the test. A run that
exits non-zero must print exactly one line on stderr (warnings aside), starting with
``watchdog``. Every example works on its own copy of a small fitted dataset and model, so
commands that write (fit, calibrate, convert --overwrite) cannot change what later examples
see.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import tempfile
from pathlib import Path

import pytest
from conftest import write_toy_splits
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from watchdog.cli.app import VERBS, build_parser, main
from watchdog.core.errors import WatchdogError
from watchdog.detectors.registry import build_detector, detector_class, detector_names

FAST = ("tpc", "tpc-proj", "tpc-corr", "ap-rms", "ap-frechet", "soft-dtw")
SETTINGS = settings(
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """``data/`` (toy splits), ``model/`` (fitted, calibrated tpc) and a few odd files."""
    root = tmp_path_factory.mktemp("fuzz")
    data = write_toy_splits(root / "data", 12, 2, seed=5, n_train=5, n_calib=5)
    model = root / "model"
    assert main(["fit", "--detector", "tpc", "--data", str(data), "--out", str(model)]) == 0
    assert main(["calibrate", "--model", str(model), "--data", str(data), "--alpha", "0.5"]) == 0
    (root / "garbage.h5").write_bytes(b"not an hdf5 file")
    (root / "notes.json").write_text('{"a": [1, 2')
    (root / "empty").mkdir()
    return root


def _invoke(argv: list[str]) -> tuple[int, str]:
    """Exit status and stderr of ``watchdog ARGV`` run in-process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: --help (0) or a bad command line (2)
            code = exc.code if isinstance(exc.code, int) else 1
    return code, err.getvalue()


def _assert_clean(argv: list[str], code: int, err: str) -> None:
    assert "Traceback" not in err, (argv, err)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("watchdog: warning:")]
    if code != 0:
        assert len(lines) == 1, (argv, err)
        assert lines[0].startswith("watchdog"), (argv, err)


# ----------------------------------------------------------------------------- --params
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-5, 300)
    | st.just(2**64)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=6,
)
# Names the detectors know (so values of the right name but any type get through), and others.
known_names = sorted(
    {k for name in FAST for k in detector_class(name)().get_params()} | {"config", "preset"}
)
param_objects = st.dictionaries(
    st.sampled_from(known_names) | st.text(max_size=6), json_values, max_size=3
)
# Values of the right type near the edges of each range (0, negatives, >= 1), where a
# detector's own checks must refuse what the types allow.
edge_values = st.integers(-2, 3) | st.floats(-1.5, 2.0) | st.sampled_from(["image", "scene", ""])


@st.composite
def fit_params(draw: st.DrawFn) -> tuple[str, str]:
    """(detector, --params text): half the time an object of that detector's own names."""
    detector = draw(st.sampled_from(FAST))
    own = sorted(detector_class(detector)().get_params())
    own_object = st.dictionaries(st.sampled_from(own), edge_values | json_values, min_size=1)
    any_object = st.dictionaries(
        st.sampled_from(known_names) | st.text(max_size=6), json_values, max_size=3
    )
    junk = st.one_of(
        any_object.map(json.dumps),
        json_values.map(json.dumps),
        st.text(max_size=20),
        st.sampled_from(["{bad", "[1]", '{"nope": 1}', "{", "null", "1e999"]),
    )
    return detector, draw(st.one_of(own_object.map(json.dumps), junk))


def _fit_then_use(world: Path, detector: str, params: str) -> int:
    """fit with ``params``; when it succeeds, calibrate and evaluate the model too."""
    with tempfile.TemporaryDirectory() as d:
        model = Path(d) / "m"
        argv = ["fit", "--detector", detector, "--data", str(world / "data")]
        argv += ["--out", str(model), "--params", params]
        code, err = _invoke(argv)
        _assert_clean(argv, code, err)
        assert code in (0, 1, 2)
        if code != 0:
            return code
        saved = json.loads((model / "detector.json").read_text())["params"]
        assert set(json.loads(params)) <= set(saved)  # what was accepted was saved as given
        for then in (["calibrate", "--alpha", "0.5"], ["evaluate"]):  # and the model works on
            argv = [then[0], "--model", str(model), "--data", str(world / "data"), *then[1:]]
            _assert_clean(argv, *_invoke(argv))
        return code


@pytest.mark.parametrize("detector", FAST)
def test_fit_edge_values_never_traceback(world, detector):
    """Every numeric parameter at -1, 0 and 1, one at a time: refused in one line or usable."""
    det = detector_class(detector)()
    numeric = [k for k, v in det.get_params().items() if isinstance(v, int | float)]
    codes = [
        _fit_then_use(world, detector, json.dumps({k: v})) for k in numeric for v in (-1, 0, 1)
    ]
    assert 1 in codes  # some edge is out of range, and was refused


@SETTINGS
@given(case=fit_params())
def test_fit_params_never_traceback(world, case):
    _fit_then_use(world, *case)


@SETTINGS
@given(name=st.sampled_from(detector_names()), params=param_objects | json_values)
def test_build_detector_raises_only_watchdog_errors(name, params):
    """Every detector, torch ones included (no training: the check runs before any data)."""
    try:
        build_detector(name, params)  # type: ignore[arg-type]
    except WatchdogError as exc:
        assert "\n" not in str(exc)


# ----------------------------------------------------------------------------- argv
def _flags(
    parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
) -> dict[tuple[str, ...], list[str]]:
    """Option strings of every verb of the tree, nested ones (``suite run``) included."""
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    if sub is None:
        return {
            prefix: [
                o for a in parser._actions for o in a.option_strings if o not in ("-h", "--help")
            ]
        }
    out: dict[tuple[str, ...], list[str]] = {}
    for name, p in sub.choices.items():
        out |= _flags(p, (*prefix, name))
    return out


FLAGS = _flags(build_parser())


def test_every_verb_is_fuzzed():
    """The command lines below come from the tree itself: every verb and all of its flags."""
    verbs = {v.__name__.rsplit(".", 1)[1] for v in VERBS}
    assert {cmd[0] for cmd in FLAGS} == verbs and len(verbs) == 13
    assert {cmd[1] for cmd in FLAGS if cmd[0] in ("suite", "policy")} == {
        "list", "run", "report", "digests", "train", "eval", "generate",
    }  # fmt: skip
    assert {"--from", "--no-videos", "--compare", "--no-stop", "--kind"} <= {
        o for opts in FLAGS.values() for o in opts
    }


@pytest.mark.parametrize("cmd", sorted(FLAGS), ids=" ".join)
def test_every_verb_has_help_and_refuses_an_unknown_flag(cmd):
    code, err = _invoke([*cmd, "--help"])
    assert code == 0 and err == ""
    argv = [*cmd, "--no-such-flag"]
    code, err = _invoke(argv)
    _assert_clean(argv, code, err)
    assert code == 2  # the verb's required arguments, or the unknown flag, in one line


# Symbolic paths, resolved in each example's own copy of the world (no valid task name is in
# the pool, so generate and monitor never start a simulation).
PATHS = ["<data>", "<data>/test.h5", "<model>", "<missing>", "<garbage.h5>", "<notes.json>"]
PATHS += ["<empty>", "<model>/detector.json", "<out>", "<out>/x.json"]
VALUES = ["-1", "0", "0.5", "2", "nan", "1e999", "x", "", "tpc", "nope", "native", "robomimic"]
VALUES += ["{bad", "[1]", '{"decay": 0.5}', '{"zz": 1}', "5,10", "a,b", "--", "-"]
commands = st.sampled_from([*FLAGS, ("nope",), ("--help",)])


@st.composite
def command_lines(draw: st.DrawFn) -> list[str]:
    cmd = draw(commands)
    tokens = draw(
        st.lists(
            st.sampled_from(FLAGS.get(cmd) or ["--x"]) | st.sampled_from(PATHS + VALUES),
            max_size=8,
        )
    )
    return [*cmd, *tokens]


def _resolve(token: str, root: Path) -> str:
    if not token.startswith("<"):
        return token
    head, _, rest = token[1:].partition(">")
    return str(root / head) + rest


@SETTINGS
@given(argv=command_lines())
def test_command_lines_never_traceback(world, argv):
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        for name in ("data", "model", "empty"):
            shutil.copytree(world / name, root / name)
        for name in ("garbage.h5", "notes.json"):
            shutil.copy(world / name, root / name)
        real = [_resolve(t, root) for t in argv]
        code, err = _invoke(real)
        _assert_clean(real, code, err)
