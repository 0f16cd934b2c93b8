import json

import h5py
import pytest

from watchdog.core.errors import DatasetError
from watchdog.formats import load_episodes
from watchdog.io.dataset import EpisodeFile, load_split, write_split
from watchdog.testing.toy import toy_dataset


@pytest.fixture(scope="module")
def eps():
    nom, fail = toy_dataset(3, 2, seed=1)
    return nom + fail


def test_round_trip_is_exact(tmp_path, eps):
    f = tmp_path / "test.h5"
    assert write_split(f, eps, meta={"seed": 1}) == len(eps)
    back = load_split(f)
    assert [e.digest() for e in back] == [e.digest() for e in eps]
    assert [e.summary() for e in back] == [e.summary() for e in eps]
    with EpisodeFile(f) as ef:
        assert (
            len(ef) == len(eps)
            and ef.meta == {"seed": 1}
            and ef.entity_names == eps[0].entity_names
        )
        assert ef[-1].onset_step == eps[-1].onset_step


def test_atomic_write_leaves_no_partial_file(tmp_path, eps):
    f = tmp_path / "train.h5"
    write_split(f, eps[:2])
    before = f.read_bytes()

    def boom():
        yield eps[0]
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_split(f, boom())
    assert f.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.h5"]


def test_mixed_tasks_refused(tmp_path, eps):
    other = eps[0].replace(task="other")
    with pytest.raises(DatasetError, match="has task 'other'"):
        write_split(tmp_path / "x.h5", [eps[0], other])


def test_truncated_file(tmp_path, eps):
    f = tmp_path / "t.h5"
    write_split(f, eps)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"t\.h5: truncated or not an HDF5 file"):
        load_split(f)


def test_wrong_schema_version_and_missing_field_and_length(tmp_path, eps):
    f = tmp_path / "v.h5"
    write_split(f, eps)
    with h5py.File(f, "r+") as h:
        h.attrs["schema_version"] = 99
    with pytest.raises(DatasetError, match="schema_version 99 is not supported"):
        load_split(f)
    write_split(f, eps)
    with h5py.File(f, "r+") as h:
        del h["episodes/000001/labels"]
    with pytest.raises(DatasetError, match="episode 000001: missing field 'labels'"):
        load_split(f)
    write_split(f, eps)
    with h5py.File(f, "r+") as h:
        lab = h["episodes/000000/labels"][()]
        del h["episodes/000000/labels"]
        h["episodes/000000/labels"] = lab[:-3]
    with pytest.raises(DatasetError, match="'labels' has .* steps, positions have"):
        load_split(f)
    with h5py.File(f, "r+") as h:
        h.attrs["n_episodes"] = 42
    with pytest.raises(DatasetError, match="header says 42 episodes"):
        EpisodeFile(f)


def test_directory_resolution(tmp_path, eps):
    write_split(tmp_path / "train.h5", eps[:2])
    assert len(load_episodes(tmp_path, "train")) == 2
    with pytest.raises(DatasetError, match="has no calib.h5"):
        load_episodes(tmp_path, "calib")
    with pytest.raises(DatasetError, match="no such dataset"):
        load_episodes(tmp_path / "nope", "train")
    json.dumps(eps[0].summary())
