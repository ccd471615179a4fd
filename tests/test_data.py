import hashlib
import zipfile

import numpy as np
import pytest

from tdcr_lib import DatasetError, RobotSpec, load_dataset, make_dataset


@pytest.fixture(scope="module")
def spec():
    return RobotSpec.paper(2)


@pytest.fixture(scope="module")
def saved(spec, tmp_path_factory):
    ds = make_dataset(spec, 40, seed=3, payload=0.005, progress=False)
    return ds, ds.save(tmp_path_factory.mktemp("d") / "ds.npz")


def test_round_trip(spec, saved):
    ds, path = saved
    back = load_dataset(path, spec=spec)
    assert len(back) == 40 and back.spec == spec
    for name in ("actions", "points", "s", "tip", "tip_rotation", "payload", "converged", "residual"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert back.metadata["seed"] == 3 and back.metadata["payload"] == 0.005
    assert back.converged.all()
    assert np.abs(back.actions).max() <= 0.03
    sh = back.shape(slice(0, 5))
    assert sh.points.shape == (5, 21, 3)


def test_same_seed_same_bytes(spec, tmp_path):
    a = make_dataset(spec, 25, seed=11, progress=False).save(tmp_path / "a.npz")
    b = make_dataset(spec, 25, seed=11, progress=False).save(tmp_path / "b.npz")
    c = make_dataset(spec, 25, seed=12, progress=False).save(tmp_path / "c.npz")
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert digest(a) == digest(b)
    assert digest(a) != digest(c)


def _rewrite(src, dst, change):
    """Copy a dataset zip, passing each member's bytes through change(name, bytes)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = change(info.filename, zin.read(info.filename))
            if data is not None:
                zout.writestr(info, data)


def test_modified_array_fails_checksum(saved, tmp_path):
    _, path = saved

    def flip(name, data):
        if name == "points.npy":
            data = bytearray(data)
            data[-3] ^= 0xFF
            return bytes(data)
        return data

    _rewrite(path, tmp_path / "x.npz", flip)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        load_dataset(tmp_path / "x.npz")


def test_missing_array_named(saved, tmp_path):
    _, path = saved
    _rewrite(path, tmp_path / "x.npz", lambda n, d: None if n == "tip.npy" else d)
    with pytest.raises(DatasetError, match=r"missing arrays \['tip'\]"):
        load_dataset(tmp_path / "x.npz")


def test_truncated_file(saved, tmp_path):
    _, path = saved
    (tmp_path / "x.npz").write_bytes(path.read_bytes()[:500])
    with pytest.raises(DatasetError, match="unreadable or corrupt"):
        load_dataset(tmp_path / "x.npz")


def test_wrong_spec_names_fields(saved):
    _, path = saved
    with pytest.raises(DatasetError, match="n_segments"):
        load_dataset(path, spec=RobotSpec.paper(3))
    with pytest.raises(DatasetError, match="coupling"):
        load_dataset(path, spec=RobotSpec.paper(2, coupling=0.5))


def test_not_a_dataset(tmp_path):
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(DatasetError, match="no metadata"):
        load_dataset(tmp_path / "plain.npz")
    with pytest.raises(DatasetError, match="no such dataset"):
        load_dataset(tmp_path / "missing.npz")


def test_bad_arguments(spec):
    with pytest.raises(ValueError, match="n must be positive"):
        make_dataset(spec, 0, seed=0)
    with pytest.raises(ValueError, match="payload"):
        make_dataset(spec, 5, seed=0, payload=-1.0)
