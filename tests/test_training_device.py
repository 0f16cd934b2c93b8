"""Where and how the torch detectors train: device selection, mixed precision, the batch pipeline.

No GPU on the development machines: the CUDA branches are exercised through the selection
logic (``torch.cuda`` availability patched where the answer depends on it) and through the
same autocast/GradScaler code on the CPU, which runs bf16 and fp16 autocast for real.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torch_geometric")

from conftest import write_toy_splits  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from watchdog.cli import main  # noqa: E402
from watchdog.cli.fit import PRECISIONS as CLI_PRECISIONS  # noqa: E402
from watchdog.core.errors import ConfigError  # noqa: E402
from watchdog.detectors.registry import make_detector  # noqa: E402
from watchdog.detectors.torch_detector import (  # noqa: E402
    PRECISIONS,
    WindowTensors,
    amp_policy,
    distinct_rows,
    resolve_device,
)
from watchdog.detectors.windows import build_windows  # noqa: E402
from watchdog.testing.toy import toy_dataset  # noqa: E402

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def toy():
    nom, fail = toy_dataset(6, 1, seed=21)
    return nom[:5], [nom[5], fail[0]]


@pytest.fixture(scope="module")
def toy_dir(tmp_path_factory):
    return write_toy_splits(tmp_path_factory.mktemp("toy"), 12, 2, seed=5, n_train=6, n_calib=4)


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


# ---------------------------------------------------------------- device selection
@pytest.mark.parametrize("cuda", [True, False])
def test_resolve_device_auto_follows_cuda(cuda, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: cuda)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1 if cuda else 0)
    want = torch.device("cuda" if cuda else "cpu")
    assert resolve_device(None) == want and resolve_device("auto") == want
    assert resolve_device("cpu") == CPU
    if cuda:
        assert resolve_device("cuda:0") == torch.device("cuda", 0)
        with pytest.raises(ConfigError, match=r"'cuda:3': only 1 CUDA device"):
            resolve_device("cuda:3")
    else:
        for name in ("cuda", "cuda:0"):
            with pytest.raises(ConfigError, match=rf"device '{name}': CUDA is not available"):
                resolve_device(name)


def test_resolve_device_refuses_other_devices():
    with pytest.raises(ConfigError, match="unknown device 'gpu0'"):
        resolve_device("gpu0")
    with pytest.raises(ConfigError, match="'meta': training runs on 'cpu' or 'cuda'"):
        resolve_device("meta")


def test_fit_on_missing_cuda_is_one_line(toy, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    det = make_detector("gnnt", preset="tiny", device="cuda", progress=False)
    with pytest.raises(ConfigError, match="CUDA is not available") as exc:
        det.fit(toy[0])
    assert "\n" not in str(exc.value)


# ---------------------------------------------------------------- mixed precision switch
def test_amp_policy_switch():
    fp32 = amp_policy(CPU, "fp32")
    assert fp32.dtype is None and fp32.scaler() is None
    lin = torch.nn.Linear(4, 3)
    x = torch.randn(2, 4)
    with fp32.autocast():  # a no-op context: float32 all the way
        assert lin(x).dtype == torch.float32 and not torch.is_autocast_enabled("cpu")
    bf16 = amp_policy(CPU, "bf16")
    assert bf16.dtype == torch.bfloat16 and bf16.scaler() is None
    with bf16.autocast():  # CPU autocast really runs the matmul in bfloat16
        assert lin(x).dtype == torch.bfloat16
    fp16 = amp_policy(CPU, "fp16")
    assert fp16.dtype == torch.float16 and isinstance(fp16.scaler(), torch.amp.GradScaler)
    with fp16.autocast():
        assert lin(x).dtype == torch.float16
    assert not torch.is_autocast_enabled("cpu")  # nothing left switched on
    with pytest.raises(ConfigError, match="precision must be one of"):
        amp_policy(CPU, "fp64")


def test_amp_policy_cuda_choices(monkeypatch):
    """On CUDA: bf16 needs hardware support (refused in one line), fp16 scales the loss."""
    cuda = torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    with pytest.raises(ConfigError, match="no bfloat16 support; use fp16"):
        amp_policy(cuda, "bf16")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    p = amp_policy(cuda, "bf16")
    assert (p.device_type, p.dtype, p.scale_loss) == ("cuda", torch.bfloat16, False)
    p = amp_policy(cuda, "fp16")
    assert (p.device_type, p.dtype, p.scale_loss) == ("cuda", torch.float16, True)


def test_cli_precisions_match_the_library():
    assert CLI_PRECISIONS == PRECISIONS


def test_unknown_precision_refused_before_fit():
    with pytest.raises(ConfigError, match="precision must be one of"):
        make_detector("ae-recon", preset="tiny", precision="half")


@pytest.mark.parametrize(
    ("name", "precision"), [("gnnt", "bf16"), ("gnnt-flow", "bf16"), ("ae-recon", "fp16")]
)
def test_mixed_precision_fit_on_cpu(name, precision, toy, tmp_path):
    """Autocast training on the CPU: a float32 CPU model, finite causal scores, the losses
    near but not equal to fp32's (autocast was on), and a save/load that keeps the scores."""
    train, tests = toy
    dets = {
        p: make_detector(name, preset="tiny", device="cpu", precision=p, progress=False).fit(train)
        for p in ("fp32", precision)
    }
    det = dets[precision]
    assert det.training_ == {"device": "cpu", "precision": precision}
    assert all(
        v.dtype == torch.float32 for v in det.model_.state_dict().values() if v.is_floating_point()
    )
    a = np.array([h["train_loss"] for h in dets["fp32"].history_])
    b = np.array([h["train_loss"] for h in det.history_])
    assert not np.array_equal(a, b) and np.allclose(a, b, rtol=0.05)
    s = det.score(tests[1])
    assert np.isfinite(s).all()
    det.save(tmp_path / "m")
    loaded = type(det).load(tmp_path / "m")
    assert np.array_equal(loaded.score(tests[1]), s)
    assert loaded.training_ == det.training_ and loaded.precision == precision


# ---------------------------------------------------------------- device is a run option
def test_device_is_a_run_option(toy, tmp_path, monkeypatch):
    """device="cpu" and "auto" give the same bits on a CPU-only machine; the header stores
    device None, so a model saved with a GPU device loads and refits anywhere."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    train, tests = toy
    a = make_detector("gnnt", preset="tiny", device="cpu", progress=False, seed=2).fit(train)
    b = make_detector("gnnt", preset="tiny", device="auto", progress=False, seed=2).fit(train)
    sa, sb = a.model_.state_dict(), b.model_.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert np.array_equal(a.score(tests[0]), b.score(tests[0]))
    a.set_params(device="cuda:1")  # as if it had been trained on a GPU machine
    a.save(tmp_path / "m")
    header = json.loads((tmp_path / "m" / "detector.json").read_text())
    assert header["params"]["device"] is None
    loaded = type(a).load(tmp_path / "m")
    assert np.array_equal(loaded.score(tests[0]), a.score(tests[0]))
    assert loaded.clone().fit(train).training_["device"] == "cpu"  # refit: auto, here the CPU


# ---------------------------------------------------------------- the batch pipeline
@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 400), min_size=1, max_size=60),
    st.integers(0, 10_000),
    st.sampled_from([(-1,), (3, -1)]),
)
def test_distinct_rows_is_unique(values, shift, shape):
    """The sort-free distinct/inverse equals torch.unique's (sorted values, same inverse)."""
    n = len(values) - len(values) % 3 if shape == (3, -1) else len(values)
    if n == 0:
        return
    f = (torch.tensor(values[:n], dtype=torch.int64) + shift).reshape(*shape)
    uniq, inv = distinct_rows(f)
    u_ref, i_ref = torch.unique(f, return_inverse=True)
    assert torch.equal(uniq, u_ref) and torch.equal(inv, i_ref)
    assert torch.equal(uniq[inv], f)


def test_window_batch_matches_eager_gathers(toy):
    """Every lazily gathered entry equals the gather it stands for, computed here directly."""
    train, _ = toy
    ws = build_windows(train, 6, 4, max(ep.T for ep in train), stride=2)
    data = WindowTensors(ws, CPU)
    idx = torch.randperm(len(ws), generator=torch.Generator().manual_seed(0))[:37]
    batch = data.batch(idx)
    assert len(batch) == 0  # nothing gathered until read
    pos, valid = torch.as_tensor(ws.positions), torch.as_tensor(ws.valid)
    f, t = torch.as_tensor(ws.frame_index)[idx], torch.as_tensor(ws.target_index)[idx]
    assert torch.equal(batch["x"], pos[f]) and torch.equal(batch["xv"], valid[f])
    assert torch.equal(batch["y"], pos[t]) and torch.equal(batch["yv"], valid[t])
    prog = torch.as_tensor(ws.progress, dtype=torch.float32)[idx]
    assert torch.equal(batch["progress"], prog)
    assert torch.equal(batch["fpos"][batch["inv"]], batch["x"])
    assert torch.equal(batch["fvalid"][batch["inv"]], batch["xv"])
    assert torch.equal(batch["fpos"], pos[torch.unique(f)])  # each frame once, in frame order
    with pytest.raises(KeyError):
        batch["nope"]


# ---------------------------------------------------------------- CLI
def test_cli_fit_device_and_precision(capsys, toy_dir, tmp_path):
    out = tmp_path / "m"
    argv = ["fit", "--detector", "ae-recon", "--preset", "tiny", "--data", toy_dir]
    code, _, err = _run(capsys, *argv, "--out", out, "--device", "cpu", "--precision", "bf16")
    assert code == 0, err
    params = json.loads((out / "detector.json").read_text())["params"]
    assert params["device"] is None and params["precision"] == "bf16"
    assert json.loads((out / "model.json").read_text())["training"] == {
        "device": "cpu",
        "precision": "bf16",
    }
    # a detector without a training device ignores the options
    code, _, err = _run(
        capsys, "fit", "--detector", "tpc", "--data", toy_dir, "--out", tmp_path / "t",
        "--device", "cpu", "--precision", "bf16",
    )  # fmt: skip
    assert code == 0, err


def test_cli_cuda_without_cuda_fails_before_reading_data(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    missing = tmp_path / "no-such-data"
    for verb in (
        ["fit", "--detector", "gnnt", "--data", missing, "--out", tmp_path / "m"],
        ["benchmark", "--task", "toy", "--detectors", "gnnt:tiny", "--out", tmp_path / "b"],
    ):
        code, _, err = _run(capsys, *verb, "--device", "cuda")
        assert code == 1 and len(err.strip().splitlines()) == 1, err
        assert "CUDA is not available" in err and "Traceback" not in err
    assert not (tmp_path / "b" / "data").exists()  # nothing generated


@pytest.mark.parametrize("flag", [["--device", "gpu"], ["--precision", "fp64"]])
def test_cli_bad_flags_are_argparse_errors(capsys, flag, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["fit", "--detector", "gnnt", "--data", str(tmp_path), "--out", "x", *flag])
    assert exc.value.code == 2
    assert flag[0] in capsys.readouterr().err


def test_benchmark_passes_run_options(toy):
    """run_benchmark's pass-through: the torch detector trains with the options, TPC ignores
    them."""
    from watchdog.evaluation.benchmark import _fit_eval

    nom, fail = toy_dataset(10, 2, seed=8)
    train, calib, test = nom[:4], nom[4:8], nom[8:] + fail
    opts = {"device": "cpu", "precision": "bf16"}
    det, _, recs, _ = _fit_eval("ae-recon:tiny", train, calib, test, 0.5, None, run_options=opts)
    assert det.training_ == {"device": "cpu", "precision": "bf16"}
    assert recs[0]["detector"] == "ae-recon:tiny"
    det, _, _, _ = _fit_eval("tpc", train, calib, test, 0.5, None, run_options=opts)
    assert "precision" not in det.get_params()
