"""Disk-backed (memmap) replay storage, the setup memory report and its warnings, and pickling.

Buffers are tiny (three 3x8x8 uint8 cameras and a vector, 200 rows) so every test runs in well under
a second; a disk buffer works exactly like a memory one except for where its arrays live.
"""

from __future__ import annotations

import copy
import gc
import json
import logging
import os
import pickle
import shutil
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_raif.common import buffer_storage as buffers
from sb3_raif.common.buffers import ReplayBufferMemoryWarning, SequenceReplayBuffer
from sb3_raif.common.dual_buffer import DualSequenceReplayBuffer

CAMS = ("cam0", "cam1", "cam2")
IMG = spaces.Box(0, 255, (3, 8, 8), np.uint8)
OBS = spaces.Dict({**{c: IMG for c in CAMS}, "state": spaces.Box(-1, 1, (4,), np.float32)})
ACT = spaces.Box(-1, 1, (2,), np.float32)
CAP = 200
EXTRAS = ("rho",)

FILES = {
    "obs_cam0.u8": 3 * 8 * 8,
    "obs_cam1.u8": 3 * 8 * 8,
    "obs_cam2.u8": 3 * 8 * 8,
    "obs_state.f32": 4 * 4,
    "actions.f32": 2 * 4,
    "rewards.f32": 4,
    "is_first.bool": 1,
    "is_terminal.bool": 1,
    "is_last.bool": 1,
    "extra_rho.f32": 4,
}  # file name -> bytes per row (n_envs = 1)


def make(storage: str = "memory", **kwargs: Any) -> SequenceReplayBuffer:
    kwargs.setdefault("extra_keys", EXTRAS)
    return SequenceReplayBuffer(CAP, OBS, ACT, device="cpu", storage=storage, **kwargs)


def episode(length: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    obs = {c: rng.integers(0, 256, (length, *IMG.shape), dtype=np.uint8) for c in CAMS}
    obs["state"] = rng.uniform(-1, 1, (length, 4)).astype(np.float32)
    action = rng.uniform(-1, 1, (length, 2)).astype(np.float32)
    action[0] = 0
    return {"obs": obs, "action": action, "reward": rng.normal(size=length).astype(np.float32)}


def fill(buf: SequenceReplayBuffer, lengths: tuple[int, ...] = (30, 50, 40)) -> None:
    """Feed episodes through add_episode() and one more through add(), as SB3 stores steps."""
    for i, length in enumerate(lengths):
        rows = buf.add_episode(episode(length, seed=i))
        buf.set_extra(0, rows, "rho", np.linspace(-1, 1, len(rows)))
    ep = episode(12, seed=99)
    for t in range(11):
        obs = {k: v[t : t + 1] for k, v in ep["obs"].items()}
        nxt = {k: v[t + 1 : t + 2] for k, v in ep["obs"].items()}
        done = np.array([t == 10])
        buf.add(obs, nxt, ep["action"][t + 1 : t + 2], ep["reward"][t + 1 : t + 2], done, [{}])


def assert_samples_equal(a: Any, b: Any) -> None:
    for field in a._fields:
        x, y = getattr(a, field), getattr(b, field)
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            for key in x:
                assert th.equal(x[key], y[key]), (field, key)
        else:
            assert th.equal(x, y), field


def assert_contents_equal(a: SequenceReplayBuffer, b: SequenceReplayBuffer) -> None:
    for key in (*CAMS, "state"):
        np.testing.assert_array_equal(a.observations[key], b.observations[key])
    for name in ("actions", "rewards", "is_first", "is_terminal", "is_last"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.extras["rho"], b.extras["rho"])
    np.testing.assert_array_equal(a._rows_written, b._rows_written)


def seeded_sample(buf: SequenceReplayBuffer, seed: int, batch_size: int, seq_len: int) -> Any:
    # The buffer samples with its own generator (pickled with it).
    buf._rng = np.random.default_rng(seed)
    return buf.sample(batch_size, seq_len)


def fake_psutil(available: int) -> SimpleNamespace:
    return SimpleNamespace(virtual_memory=lambda: SimpleNamespace(available=available))


def memmaps(buf: SequenceReplayBuffer) -> list[np.ndarray]:
    return buf._storage_arrays()


# ---------------------------------------------------------------------------------------- behaviour


def test_disk_and_memory_give_identical_samples(tmp_path: Path) -> None:
    mem, disk = make(), make("disk", storage_path=tmp_path / "replay")
    fill(mem)
    fill(disk)
    assert_contents_equal(mem, disk)
    for seq_len in (1, 8, 25):
        s_mem = seeded_sample(mem, 123, 16, seq_len)
        s_disk = seeded_sample(disk, 123, 16, seq_len)
        assert_samples_equal(s_mem, s_disk)
        for t in (*s_disk.obs.values(), s_disk.action, s_disk.reward, *s_disk.extras.values()):
            assert type(t) is th.Tensor
        assert s_disk.obs["cam0"].dtype == th.uint8  # images stay uint8
    rows = disk.last_episode_rows(0)
    got, ref = disk.get_rows(0, rows), mem.get_rows(0, rows)
    for key in ("action", "reward", "is_first", "is_last", "rho"):
        assert type(got[key]) is np.ndarray  # copies, not views of the files
        np.testing.assert_array_equal(got[key], ref[key])
    assert type(got["obs"]["cam1"]) is np.ndarray
    assert type(disk.get_extra(0, rows, "rho")) is np.ndarray


def test_disk_arrays_are_memmaps_in_named_files(tmp_path: Path) -> None:
    path = tmp_path / "new" / "replay"  # created, parents included
    buf = make("disk", storage_path=path)
    assert buf.storage == "disk" and buf.storage_path == str(path)
    assert all(isinstance(a, np.memmap) for a in memmaps(buf))
    assert isinstance(make().actions, np.ndarray) and not isinstance(make().actions, np.memmap)
    names = {p.name for p in path.iterdir()}
    assert names == {*FILES, buffers._MARKER}
    for name, per_row in FILES.items():
        assert (path / name).stat().st_size == CAP * per_row, name
    assert sorted(json.loads((path / buffers._MARKER).read_text())["files"]) == sorted(FILES)
    assert buf.memory_bytes() == CAP * sum(FILES.values())
    fill(buf)
    for arr in memmaps(buf):
        arr.flush()
    on_disk = np.fromfile(path / "rewards.f32", dtype=np.float32).reshape(CAP, 1)
    np.testing.assert_array_equal(on_disk, buf.rewards)


def test_non_dict_observations_use_obs_file(tmp_path: Path) -> None:
    buf = SequenceReplayBuffer(10, IMG, ACT, device="cpu", n_envs=2, storage="disk", storage_path=tmp_path)
    assert (tmp_path / "obs.u8").stat().st_size == 5 * 2 * 3 * 8 * 8
    assert isinstance(buf.observations, np.memmap)


def test_invalid_storage_values() -> None:
    with pytest.raises(ValueError, match=r"storage must be one of \('memory', 'disk'\), got 'ssd'"):
        make("ssd")
    with pytest.raises(ValueError, match="storage_path is only used with storage='disk'"):
        make("memory", storage_path="/tmp/somewhere")


# ---------------------------------------------------------------------------------------- directories


def test_temp_dir_is_removed_with_the_buffer() -> None:
    buf = make("disk")
    path = Path(buf.storage_path)
    assert path.is_dir() and path.name.startswith("sb3_raif_replay_")
    fill(buf)
    buf.sample(4, 8)
    del buf
    gc.collect()
    assert not path.exists()


def test_user_storage_path_is_never_deleted(tmp_path: Path) -> None:
    buf = make("disk", storage_path=tmp_path / "keep")
    fill(buf)
    del buf
    gc.collect()
    assert (tmp_path / "keep" / "obs_cam0.u8").is_file()


def test_foreign_directory_is_not_clobbered(tmp_path: Path) -> None:
    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match=r"not empty .*thesis\.tex.*refusing to overwrite"):
        make("disk", storage_path=tmp_path)
    assert (tmp_path / "thesis.tex").read_text() == "precious"
    # Our own files next to foreign ones do not make the directory ours either.
    other = tmp_path / "replay"
    make("disk", storage_path=other)
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"notes\.txt"):
        make("disk", storage_path=other)
    with pytest.raises(ValueError, match="not a directory"):
        make("disk", storage_path=tmp_path / "thesis.tex")


def test_directory_of_an_earlier_buffer_is_reused(tmp_path: Path) -> None:
    old = make("disk", storage_path=tmp_path, extra_keys=("rho", "old_key"))
    fill(old)
    old_rewards = np.array(old.rewards)
    new = make("disk", storage_path=tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {*FILES, buffers._MARKER}  # extra_old_key.f32 of the earlier buffer is gone
    assert not np.asarray(new.rewards).any()  # fresh zeros, not the earlier buffer's rows
    # The earlier buffer, still alive, keeps its own (unlinked) data instead of crashing.
    np.testing.assert_array_equal(old.rewards, old_rewards)


# ---------------------------------------------------------------------------------------- pickling


@pytest.mark.parametrize("protocol", [4, 5])
def test_pickled_disk_buffer_is_self_contained(
    protocol: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Small pieces, so that arrays span several of them and unwritten ones are skipped.
    monkeypatch.setattr(buffers, "_PICKLE_CHUNK_BYTES", 1000)
    buf = make("disk", storage_path=tmp_path / "replay")
    fill(buf, lengths=(20,))  # a third of the ring stays zero
    data = pickle.dumps(buf, protocol=protocol)
    if protocol == 5:  # the zero pieces are left out of the pickle
        assert len(data) < buf.memory_bytes()
    loaded = pickle.loads(data)
    assert loaded.storage == "disk" and loaded.storage_path != buf.storage_path
    assert Path(loaded.storage_path).parent == tmp_path  # next to the old directory
    assert all(isinstance(a, np.memmap) for a in memmaps(loaded))
    assert all(Path(a.filename).parent == Path(loaded.storage_path) for a in memmaps(loaded))
    assert_contents_equal(buf, loaded)
    assert_samples_equal(seeded_sample(buf, 0, 8, 10), seeded_sample(loaded, 0, 8, 10))
    # The copy is independent of the original's files, and still writable.
    shutil.rmtree(tmp_path / "replay")
    fill(loaded, lengths=(10,))
    assert loaded.size() == buf.size() + 10 + 12
    restored = Path(loaded.storage_path)
    assert {p.name for p in restored.iterdir()} == {*FILES, buffers._MARKER}
    del loaded
    gc.collect()
    assert not restored.exists()  # the restore dir belongs to the loaded buffer


def test_save_and_load_replay_buffer_files(tmp_path: Path) -> None:
    buf = make("disk")
    fill(buf)
    old_dir = Path(buf.storage_path)
    save_to_pkl(tmp_path / "buffer.pkl", buf)
    reference = copy.deepcopy(buf)  # deepcopy goes through the same state: another fresh dir
    assert reference.storage_path not in (buf.storage_path, None)
    del buf
    gc.collect()
    assert not old_dir.exists()  # the original temp dir is gone; the pickle has the data
    loaded = load_from_pkl(tmp_path / "buffer.pkl")
    assert loaded.storage == "disk" and Path(loaded.storage_path).is_dir()
    assert_contents_equal(reference, loaded)


def test_shallow_copy_shares_files() -> None:
    buf = make("disk")
    dup = copy.copy(buf)
    assert dup.rewards is buf.rewards and dup.storage_path == buf.storage_path
    path = Path(buf.storage_path)
    del buf
    gc.collect()
    assert path.is_dir()  # still used by the copy
    del dup
    gc.collect()
    assert not path.exists()


def test_memory_buffer_pickles_as_before() -> None:
    buf = make()
    fill(buf)
    state = buf.__getstate__()
    assert state["storage"] == "memory" and type(state["rewards"]) is np.ndarray
    assert_contents_equal(buf, pickle.loads(pickle.dumps(buf)))
    # A pickle from before storage existed has none of its attributes: it loads as memory storage.
    for key in ("storage", "storage_path", "_owned_dir", "_restore_parent", "_storage_files"):
        del state[key]
    old = SequenceReplayBuffer.__new__(SequenceReplayBuffer)
    old.__setstate__(state)
    assert old.storage == "memory" and old.storage_path is None
    assert old.memory_report()["storage"] == "memory"


def test_memory_pickle_holds_only_the_rows_written_until_the_ring_wraps() -> None:
    buf = make()
    fill(buf, lengths=(30,))  # 30 + 12 of CAP = 200 rows
    data = pickle.dumps(buf, protocol=5)
    assert len(data) < 0.3 * buf.memory_bytes()
    loaded = pickle.loads(data)
    assert_contents_equal(buf, loaded)  # full-capacity arrays, zeros after the written rows
    assert all(a.shape[0] == CAP for a in loaded._storage_arrays())
    assert_samples_equal(seeded_sample(buf, 3, 4, 6), seeded_sample(loaded, 3, 4, 6))
    # the restored buffer goes on filling and wrapping like the original
    for b in (buf, loaded):
        fill(b, lengths=(90, 90, 60))
    assert buf.full.all() and loaded.full.all()
    assert_contents_equal(buf, loaded)
    # a full ring pickles whole
    assert len(pickle.dumps(buf, protocol=5)) > buf.memory_bytes()
    assert "_pickled_capacity" not in loaded.__dict__


# ---------------------------------------------------------------------------------------- report


def test_memory_report_numbers(tmp_path: Path) -> None:
    mem = make().memory_report()
    images = CAP * 3 * 3 * 8 * 8
    assert mem["bytes_images"] == images
    assert mem["bytes_total"] == CAP * sum(FILES.values()) == mem["bytes_images"] + mem["bytes_other"]
    assert mem["storage"] == "memory" and mem["path"] is None and mem["free_disk"] is None
    assert mem["available_ram"] is None or mem["available_ram"] > 0
    disk = make("disk", storage_path=tmp_path).memory_report()
    assert {k: disk[k] for k in ("bytes_total", "bytes_images", "bytes_other")} == {
        k: mem[k] for k in ("bytes_total", "bytes_images", "bytes_other")
    }
    assert disk["storage"] == "disk" and disk["path"] == str(tmp_path)
    assert disk["free_disk"] == shutil.disk_usage(tmp_path).free or disk["free_disk"] > 0


def test_setup_logs_one_info_line(caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(buffers, "psutil", fake_psutil(22 * 10**9))
    with caplog.at_level(logging.INFO, logger="sb3_raif.buffers"):
        make()
    lines = [r for r in caplog.records if r.name == "sb3_raif.buffers"]
    assert len(lines) == 1 and lines[0].levelno == logging.INFO
    assert lines[0].getMessage() == (
        "replay buffer: 0.1 MB (images 0.1 MB uint8, other 0.0 MB), storage=memory, available RAM 22.0 GB"
    )


def test_ram_warning_when_the_buffer_does_not_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(buffers, "psutil", fake_psutil(1000))
    with pytest.warns(ReplayBufferMemoryWarning, match=r"storage='disk', storage_path=") as record:
        make()
    assert "0.0 MB is available" in str(record[0].message)
    assert record[0].filename == __file__  # points at the code that built the buffer
    monkeypatch.setattr(buffers, "psutil", fake_psutil(10**12))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make()


def test_disk_buffer_larger_than_ram_does_not_warn(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(buffers, "psutil", fake_psutil(1000))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        buf = make("disk", storage_path=tmp_path)
    assert buf.memory_report()["bytes_total"] > buf.memory_report()["available_ram"]


def test_disk_warning_when_the_files_do_not_fit(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(shutil, "disk_usage", lambda path: SimpleNamespace(total=10**6, used=0, free=10))
    with pytest.warns(ReplayBufferMemoryWarning, match=r"more disk space.*\(SIGBUS\)"):
        make("disk", storage_path=tmp_path)


def test_no_ram_figure_without_psutil_or_meminfo(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(buffers, "psutil", None)
    monkeypatch.setattr(buffers, "_available_ram", lambda: None)
    with caplog.at_level(logging.INFO, logger="sb3_raif.buffers"), warnings.catch_warnings():
        warnings.simplefilter("error")
        make()
    assert caplog.records[-1].getMessage().endswith("available RAM unknown")


# ---------------------------------------------------------------------------------------- dual buffer


def test_dual_buffer_keeps_positive_files_in_a_subdirectory(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="sb3_raif.buffers"):
        dual = DualSequenceReplayBuffer(
            CAP, OBS, ACT, device="cpu", positive_buffer_size=50, storage="disk", storage_path=tmp_path
        )
    assert len([r for r in caplog.records if r.name == "sb3_raif.buffers"]) == 1  # M and M+ together
    assert dual.positive.storage == "disk"
    assert dual.positive.storage_path == str(tmp_path / "positive")
    assert (tmp_path / "positive" / "obs_cam0.u8").stat().st_size == 50 * 3 * 8 * 8
    assert (tmp_path / "obs_cam0.u8").stat().st_size == CAP * 3 * 8 * 8
    assert isinstance(dual.positive.observations["cam2"], np.memmap)
    report = dual.memory_report()
    assert report["bytes_total"] == dual.memory_bytes()
    assert report["bytes_images"] == (CAP + 50) * 3 * 3 * 8 * 8
    rows = dual.add_episode(episode(20, seed=1))
    dual.add_positive(0, rows)
    np.testing.assert_array_equal(
        dual.positive.observations["cam0"][:20, 0], episode(20, seed=1)["obs"]["cam0"]
    )
    # The directory, positive/ included, is ours: a new dual buffer may reuse it.
    DualSequenceReplayBuffer(CAP, OBS, ACT, device="cpu", storage="disk", storage_path=tmp_path)


def test_dual_buffer_temp_dir_and_pickle() -> None:
    dual = DualSequenceReplayBuffer(CAP, OBS, ACT, device="cpu", positive_buffer_size=50, storage="disk")
    root = Path(dual.storage_path)
    assert Path(dual.positive.storage_path) == root / "positive"
    rows = dual.add_episode(episode(20, seed=3))
    dual.add_positive(0, rows)
    loaded = pickle.loads(pickle.dumps(dual, protocol=5))
    for buf in (loaded, loaded.positive):
        assert buf.storage == "disk" and Path(buf.storage_path).is_dir()
        assert Path(buf.storage_path).parent == root.parent  # M+ is not restored inside M's old dir
    np.testing.assert_array_equal(loaded.positive.observations["cam1"], dual.positive.observations["cam1"])
    assert loaded.positive.device == loaded.device
    del dual
    gc.collect()
    assert not root.exists()
    assert not os.path.exists(str(root / "positive"))


def _resident_bytes() -> int:
    with open(f"/proc/{os.getpid()}/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the resident size from /proc")
def test_a_buffer_built_after_a_freed_one_takes_no_ram_until_written() -> None:
    """With RAIF(tune_cpu=True)'s allocator setting large blocks come from the heap; a buffer built
    where a freed one was must still cost RAM only for the rows written (np.zeros would clear, and
    so commit, the reused block: a second 1e6-row image buffer in one process took all of it)."""
    from sb3_raif.common.performance import tune_cpu_allocator

    tune_cpu_allocator()
    images = spaces.Box(0, 255, (3, 64, 64), np.uint8)  # 12 KiB a row: 240 MiB for 20,000 rows
    action = spaces.Box(-1, 1, (2,), np.float32)

    def build() -> SequenceReplayBuffer:
        return SequenceReplayBuffer(20_000, images, action, device="cpu", report_memory=False)

    first = build()  # never written: none of its pages is resident
    del first
    gc.collect()
    before = _resident_bytes()
    second = build()
    grown = _resident_bytes() - before
    assert grown < 64 * 2**20, f"building a 240 MiB buffer took {grown / 2**20:.0f} MiB of RAM"
    assert not second.observations.any() and second.observations.flags.writeable
