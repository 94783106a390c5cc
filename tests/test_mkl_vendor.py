"""The MKL preload library: what MKL reports, the build, the command line, the warning and the IG's tanh."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings

import pytest
import torch as th

from sb3_raif import mkl_preload
from sb3_raif.common import mkl_vendor
from sb3_raif.raif import info_gain

needs_cc = pytest.mark.skipif(
    not any(shutil.which(c) for c in ("cc", "gcc", "clang")), reason="needs a C compiler"
)
needs_mkl = pytest.mark.skipif(mkl_vendor.mkl_fast_kernels() is None, reason="torch without MKL's check")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    return tmp_path


def _probe(env: dict[str, str]) -> str:
    code = "from sb3_raif.common.mkl_vendor import mkl_fast_kernels; print(mkl_fast_kernels())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_mkl_fast_kernels_is_a_flag_or_none():
    assert mkl_vendor.mkl_fast_kernels() in (True, False, None)
    assert mkl_vendor.describe_mkl().startswith("MKL: ")


@needs_cc
def test_build_is_cached_and_named_by_its_source(cache):
    path = mkl_vendor.build_mkl_shim()
    assert path.is_file() and path.parent == cache / "sb3_raif" and path == mkl_vendor.mkl_shim_path()
    stamp = path.stat().st_mtime_ns
    assert mkl_vendor.build_mkl_shim() == path and path.stat().st_mtime_ns == stamp
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary files left


def test_build_failure_is_a_clear_error(cache):
    with pytest.raises(RuntimeError, match=r"build.*failed"):
        mkl_vendor.build_mkl_shim(compiler="false")
    assert not mkl_vendor.mkl_shim_path().exists()
    with pytest.raises(RuntimeError, match="needs a C compiler"):
        mkl_vendor.build_mkl_shim(compiler="no-such-compiler-sb3-raif")


@needs_cc
@needs_mkl
def test_preloaded_library_turns_on_mkls_own_kernels(cache):
    env = dict(os.environ, LD_PRELOAD=str(mkl_vendor.build_mkl_shim()))
    assert _probe(env) == "True"
    env.pop("LD_PRELOAD")
    # Without it, MKL's own answer for this CPU (True on Intel CPUs, False on others).
    without = _probe(env)
    assert without in ("True", "False")
    if "LD_PRELOAD" not in os.environ:
        assert without == str(mkl_vendor.mkl_fast_kernels())


@needs_cc
def test_command_line_prints_the_path_unless_not_needed(cache, monkeypatch, capsys):
    monkeypatch.setattr(mkl_preload, "mkl_fast_kernels", lambda: True)
    assert mkl_preload.main(["--if-needed"]) == 0
    assert capsys.readouterr().out == ""
    assert mkl_preload.main([]) == 0
    assert capsys.readouterr().out.strip() == str(mkl_vendor.mkl_shim_path())
    monkeypatch.setattr(mkl_preload, "mkl_fast_kernels", lambda: False)
    assert mkl_preload.main(["--if-needed"]) == 0
    assert capsys.readouterr().out.strip() == str(mkl_vendor.mkl_shim_path())


def test_command_line_without_compiler(cache, monkeypatch, capsys):
    monkeypatch.setattr(mkl_preload, "mkl_fast_kernels", lambda: False)
    monkeypatch.setattr(mkl_vendor.shutil, "which", lambda name: None)
    assert mkl_preload.main(["--if-needed"]) == 0  # make demo goes on without it
    captured = capsys.readouterr()
    assert captured.out == "" and "needs a C compiler" in captured.err
    assert mkl_preload.main([]) == 1


@needs_cc
def test_module_runs_as_a_command(cache):
    out = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "sb3_raif.mkl_preload"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == str(mkl_vendor.mkl_shim_path())


def test_warns_once_where_mkl_is_generic(monkeypatch):
    monkeypatch.setattr(mkl_vendor, "_warned", False)
    monkeypatch.setattr(mkl_vendor, "mkl_fast_kernels", lambda: False)
    with pytest.warns(UserWarning, match="LD_PRELOAD"):
        assert mkl_vendor.warn_if_mkl_generic()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mkl_vendor.warn_if_mkl_generic()  # once per process
    monkeypatch.setattr(mkl_vendor, "_warned", False)
    monkeypatch.setattr(mkl_vendor, "mkl_fast_kernels", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not mkl_vendor.warn_if_mkl_generic()


@pytest.mark.parametrize("fast, identity", [(False, True), (True, False), (None, False)])
def test_ig_tanh_uses_the_identity_only_where_mkl_is_generic(monkeypatch, fast, identity):
    calls = []
    real = info_gain._tanh_identity_
    monkeypatch.setattr(info_gain, "mkl_fast_kernels", lambda: fast)
    monkeypatch.setattr(info_gain, "_tanh_identity_", lambda x: calls.append(1) or real(x))
    x = th.linspace(-5, 5, 101)
    got = info_gain._tanh_(x.clone())
    assert th.allclose(got, th.tanh(x), rtol=0.0, atol=3e-7)
    assert bool(calls) == identity
