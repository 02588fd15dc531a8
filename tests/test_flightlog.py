"""Flight-log file format: round trip and clear errors for bad files."""

from __future__ import annotations

import io
import json
import os
import time
import zipfile

import numpy as np
import pytest

import flightrl
from flightrl.flightlog import (
    MAX_STEPS,
    SCHEMA_VERSION,
    EpisodeRecorder,
    FlightLog,
    load,
    save,
)


def make_log(n: int = 50, *, optional: bool = True, seed: int = 0) -> FlightLog:
    """A synthetic episode through EpisodeRecorder (optional arrays on or off)."""
    rng = np.random.default_rng(seed)
    rec = EpisodeRecorder(capacity=8)  # small, so the buffers grow a few times
    for i in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        kw = {}
        if optional:
            kw = dict(
                reward_terms={"pos": -rng.random(), "att": -rng.random()},
                lookahead=rng.normal(size=(3, 3)),
                rotor_rpm=rng.random(4) * 5000,
                wind=rng.normal(size=3),
                extras={"q_value": rng.normal(), "td_error": rng.normal()},
            )
        rec.append(
            t=0.01 * i, pos=rng.normal(size=3), vel=rng.normal(size=3), quat=q,
            rates=rng.normal(size=3), action=rng.random(4), reward=float(rng.random()),
            ref_pos=rng.normal(size=3), ref_vel=rng.normal(size=3), ref_quat=q,
            ref_rates=rng.normal(size=3), **kw,
        )
    return rec.finish(
        aircraft="quadrotor", manoeuvre={"name": "circle", "radius_m": 2.0}, seed=7,
        wind_spec={"kind": "gusts", "mean_mps": [1.0, 0.0, 0.0]}, sim_rate_hz=120.0,
        agent_rate_hz=60.0, initial_conditions={"h_m": 10.0, "psi_rad": 0.5},
        initial_state={"pos": [0.0, 0.0, 10.0]}, ic={"ic/h-sl-ft": 32.8, "model": "quad"},
        controller="ppo:run42", terminated=True, truncated=False, reason="crash", success=False,
        action_names=["m1", "m2", "m3", "m4"], vehicle={"arm_length_m": 0.2},
        events=[{"t": 0.1, "kind": "gust", "message": "gust 3 m/s"}], extra={"note": "x"},
    )


def assert_same(a: FlightLog, b: FlightLog) -> None:
    assert a.meta() == b.meta()
    aa, ba = a.arrays(), b.arrays()
    assert sorted(aa) == sorted(ba)
    for key in aa:
        np.testing.assert_array_equal(aa[key], ba[key], err_msg=key)


@pytest.mark.parametrize("compress", [True, False])
def test_round_trip_all_fields(tmp_path, compress):
    log = make_log()
    assert log.lookahead.shape == (50, 3, 3) and log.rotor_rpm.shape == (50, 4)
    assert log.flightrl_version == flightrl.__version__
    assert log.episode_return == pytest.approx(log.reward.sum())
    path = save(log, tmp_path / "ep.npz", compress=compress)
    assert [p.name for p in tmp_path.iterdir()] == ["ep.npz"]  # no temp file left behind
    back = load(path)
    assert_same(log, back)
    assert back.schema_version == SCHEMA_VERSION and back.seed == 7 and back.success is False
    # Plain numpy can read it, with the documented keys.
    with np.load(path) as z:
        assert {"t", "pos", "reward_term/pos", "extra/td_error", "meta_json"} <= set(z.files)
        assert json.loads(str(z["meta_json"]))["aircraft"] == "quadrotor"


def test_round_trip_without_optional(tmp_path):
    log = make_log(optional=False)
    back = load(save(log, tmp_path / "ep.npz"))
    assert back.lookahead is None and back.rotor_rpm is None and back.wind is None
    assert back.reward_terms == {} and back.extras == {}
    assert_same(log, back)


def test_recorder_backfills_late_optional_and_copies_inputs():
    rec = EpisodeRecorder(capacity=2)
    pos = np.zeros(3)
    for i in range(5):
        pos[:] = i  # the caller reuses its buffer
        kw = {"extras": {"td_error": float(i)}} if i >= 3 else {}
        rec.append(t=i, pos=pos, vel=pos, quat=[1, 0, 0, 0], rates=pos, action=[0.0, 1.0],
                   reward=1.0, ref_pos=pos, ref_vel=pos, ref_quat=[1, 0, 0, 0], ref_rates=pos, **kw)
    log = rec.finish()
    np.testing.assert_array_equal(log.pos[:, 0], np.arange(5))
    np.testing.assert_array_equal(log.extras["td_error"][3:], [3.0, 4.0])
    assert np.isnan(log.extras["td_error"][:3]).all()
    assert len(rec) == 0


def test_recorder_rejects_bad_shape_and_unknown_meta():
    rec = EpisodeRecorder()
    good = dict(t=0.0, pos=np.zeros(3), vel=np.zeros(3), quat=[1, 0, 0, 0], rates=np.zeros(3),
                action=np.zeros(4), reward=0.0, ref_pos=np.zeros(3), ref_vel=np.zeros(3),
                ref_quat=[1, 0, 0, 0], ref_rates=np.zeros(3))
    rec.append(**good)
    with pytest.raises(ValueError, match="action has shape"):
        rec.append(**{**good, "action": np.zeros(3)})
    with pytest.raises(ValueError, match="unknown flight-log metadata"):
        rec.finish(aircraft_name="typo")


def test_validate_shape_mismatch():
    log = make_log(10, optional=False)
    log.ref_pos = log.ref_pos[:-1]
    with pytest.raises(ValueError, match=r"'ref_pos' has shape \(9, 3\), expected \(10, 3\)"):
        log.validate()


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load(tmp_path / "nope.npz")


def test_truncated_file(tmp_path):
    path = save(make_log(), tmp_path / "ep.npz")
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 10):
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=rf"{path}: not a flightrl flight log \("):
            load(path)


@pytest.mark.parametrize("compress", [True, False])
def test_corrupt_bytes(tmp_path, compress):
    path = save(make_log(), tmp_path / "ep.npz", compress=compress)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:  # flip bytes inside the stored 'pos' member
        info = z.getinfo("pos.npy")
    start = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    data[start : start + 8] = bytes(b ^ 0xFF for b in data[start : start + 8])
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=rf"{path}: not a flightrl flight log \(corrupt"):
        load(path)


def test_non_npz_files(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("hello, not a zip\n")
    with pytest.raises(ValueError, match=rf"{text}: not a flightrl flight log"):
        load(text)
    npy = tmp_path / "array.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(ValueError, match=rf"{npy}: not a flightrl flight log \(a .npy"):
        load(npy)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match=rf"{other}: not a flightrl flight log \(no 'meta_json'"):
        load(other)


def _rewrite(path, drop=(), meta_update=None):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k not in drop}
    meta = json.loads(str(arrays["meta_json"]))
    meta.update(meta_update or {})
    arrays["meta_json"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)


def test_wrong_schema_version(tmp_path):
    path = save(make_log(), tmp_path / "ep.npz")
    _rewrite(path, meta_update={"schema_version": 7})
    with pytest.raises(
        ValueError, match=rf"{path}: schema version 7 is newer than this flightrl supports \(1\)"
    ):
        load(path)
    _rewrite(path, meta_update={"schema_version": "one"})
    with pytest.raises(ValueError, match=rf"{path}: not a flightrl flight log \(schema_version"):
        load(path)


def test_missing_array(tmp_path):
    path = save(make_log(), tmp_path / "ep.npz")
    _rewrite(path, drop=("vel",))
    with pytest.raises(ValueError, match=rf"{path}: missing array 'vel'"):
        load(path)


def test_shape_mismatch_in_file(tmp_path):
    path = save(make_log(), tmp_path / "ep.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["quat"] = arrays["quat"][:, :3]
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=rf"{path}: array 'quat' has shape \(50, 3\)"):
        load(path)


def test_save_refuses_invalid_log(tmp_path):
    log = make_log(5, optional=False)
    log.action_names = ["only_one"]
    with pytest.raises(ValueError, match="ep.npz: cannot save"):
        save(log, tmp_path / "ep.npz")
    assert list(tmp_path.iterdir()) == []


def _npy_header(shape, dtype="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False,
                                                "shape": shape})
    return buf.getvalue()


def test_crafted_archive_is_refused_from_its_headers(tmp_path):
    """A zip bomb: 'extra/big' declares (50, 800000) float64 (305 MiB) of deflated zeros in a
    ~0.3 MB file. The loader used to decompress it all (and a larger one of 1.4 MB took 1.7 GB);
    the headers now say it is far bigger than a real log of this file size."""
    path = save(make_log(), tmp_path / "ep.npz")
    big = (50, 800_000)
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("extra/big.npy", "w", force_zip64=True) as f:
            f.write(_npy_header(big))
            zeros = bytes(1 << 20)
            for _ in range(big[0] * big[1] * 8 >> 20):
                f.write(zeros)
    assert path.stat().st_size < 2 << 20
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=rf"{path}: not a flightrl flight log \(its arrays would "
                                         r"take 3\d\d MiB, more than \d+ MiB"):
        load(path)
    assert time.perf_counter() - t0 < 2


@pytest.mark.parametrize("member, header, words", [
    ("pos", ((50, 3), "|O"), "has dtype object"),
    ("pos", ((50, 3, 2), "<f8"), r"array 'pos' has shape \(50, 3, 2\), expected \(50, 3\)"),
    ("t", ((MAX_STEPS + 1,), "<f8"), "more than a flight log may have"),
    ("meta_json", ((4,), "<U8"), "bad meta_json"),
])
def test_bad_headers_are_refused_before_reading(tmp_path, member, header, words):
    """The member's header alone is wrong (its data is cut off): the error must come from the
    header, not from reading the data."""
    path = save(make_log(), tmp_path / "ep.npz")
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist() if i.filename != f"{member}.npy"}
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
        z.writestr(f"{member}.npy", _npy_header(*header) + b"\0" * 16)
    with pytest.raises(ValueError, match=rf"{path}: .*{words}"):
        load(path)


def test_saved_logs_are_readable_by_others(tmp_path):
    old = os.umask(0o022)
    try:
        path = save(make_log(5), tmp_path / "ep.npz")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644
