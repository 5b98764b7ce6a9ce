"""The pre-arm check's verdicts kept between starts (`maglev_hil/prearm_cache.py`): a hit is
exactly what the check said (a report or a refusal), anything else about the inputs is a
miss, and an entry that is not one is never believed."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from maglev_hil import prearm_cache
from maglev_hil.config import CONFIG_DIR, load_controller, load_plant
from maglev_hil.prearm import PrearmError, check


@pytest.fixture(scope="module")
def pc():
    return load_plant(CONFIG_DIR / "plant" / "paper.yaml")


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The real check, run and counted (a spy, not a stand-in)."""
    seen: list[str] = []

    def counted(cc, pc, period_s, horizon_s):
        seen.append(cc.name)
        return check(cc, pc, period_s, horizon_s)

    monkeypatch.setattr(prearm_cache, "check", counted)
    return seen


def _ctrl(name: str):
    return load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")


def _entry(root: Path) -> Path:
    (path,) = (root / "prearm").glob("*.json")
    return path


def test_a_second_start_takes_the_first_verdict(tmp_path, pc, calls):
    cc = _ctrl("ppi_tuned")
    first = prearm_cache.cached_check(cc, pc, 1e-3, root=tmp_path)
    again = prearm_cache.cached_check(cc, pc, 1e-3, root=tmp_path)
    assert calls == ["ppi_tuned"]  # simulated once
    assert again == first == dataclasses.replace(check(cc, pc, 1e-3),
                                                 elapsed_s=first.elapsed_s)
    assert _entry(tmp_path).stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_a_refusal_is_kept_and_said_again_word_for_word(tmp_path, pc, calls):
    bad = dataclasses.replace(_ctrl("ft_ppi_sim"), discretization="explicit")
    with pytest.raises(PrearmError) as first:
        prearm_cache.cached_check(bad, pc, 1e-3, root=tmp_path)
    with pytest.raises(PrearmError) as again:
        prearm_cache.cached_check(bad, pc, 1e-3, root=tmp_path)
    assert calls == ["ft_ppi_sim"] and str(again.value) == str(first.value)
    assert "diverged" in str(first.value)


def test_any_other_input_is_a_miss(tmp_path, pc, calls):
    cc = _ctrl("ppi_tuned")
    g = cc.gains
    other = dataclasses.replace(cc, gains=dataclasses.replace(g, k1=g.k1 * 1.01))
    heavier = dataclasses.replace(pc, params=dataclasses.replace(pc.params,
                                                                 m_kg=pc.params.m_kg * 1.01))
    for args in ((cc, pc, 1e-3, 2.0), (other, pc, 1e-3, 2.0), (cc, heavier, 1e-3, 2.0),
                 (cc, pc, 2e-3, 2.0), (cc, pc, 1e-3, 1.0)):
        prearm_cache.cached_check(*args, root=tmp_path)
    assert len(calls) == 5 and len(list((tmp_path / "prearm").glob("*.json"))) == 5


def test_the_key_holds_the_code(monkeypatch, pc):
    cc = _ctrl("ppi_tuned")
    before = prearm_cache.key(cc, pc, 1e-3, 2.0)
    monkeypatch.setattr(prearm_cache, "_code_digest", lambda: b"another build")
    assert prearm_cache.key(cc, pc, 1e-3, 2.0) != before


@pytest.mark.parametrize("planted", ["garbage", "wrong shape", "no format", "too large",
                                     "a link", "deep", "another period", "bool format",
                                     "a fifo"])
def test_an_entry_that_is_not_one_is_recomputed(tmp_path, pc, calls, planted):
    cc = _ctrl("ppi_tuned")
    good = prearm_cache.cached_check(cc, pc, 1e-3, root=tmp_path)
    path = _entry(tmp_path)
    lie = json.loads(path.read_text())
    lie["report"]["warnings"] = ["a planted warning"]
    if planted == "garbage":
        path.write_bytes(b"\x00{not json")
    elif planted == "wrong shape":
        path.write_text(json.dumps({"format": 1, "report": [1, 2]}))
    elif planted == "no format":
        path.write_text(json.dumps({"report": lie["report"]}))
    elif planted == "too large":
        path.write_text(json.dumps(lie) + " " * prearm_cache.MAX_ENTRY)
    elif planted == "deep":  # json's recursion limit, inside the size bound
        path.write_text('{"format": 1, "report": ' + "[" * 30000 + "]" * 30000 + "}")
    elif planted == "another period":
        path.write_text(json.dumps({"format": 1, "report": {**lie["report"], "period_s": 2e-3}}))
    elif planted == "bool format":
        path.write_text(json.dumps({**lie, "format": True}))
    elif planted == "a fifo":  # never waited on
        path.unlink()
        os.mkfifo(path, 0o600)
    else:
        target = tmp_path / "elsewhere.json"
        target.write_text(json.dumps(lie))
        path.unlink()
        path.symlink_to(target)
    again = prearm_cache.cached_check(cc, pc, 1e-3, root=tmp_path)
    assert len(calls) == 2 and again.warnings == good.warnings == ()
    assert not path.is_symlink() and json.loads(path.read_text())["report"]["warnings"] == []


@pytest.mark.parametrize("how", ["writable by others", "a link to another directory"])
def test_a_cache_directory_another_user_could_write_is_not_used(tmp_path, pc, calls, how):
    """A pass verdict planted where another user can write (a world-writable cache home, a
    link to their directory) must never let a config skip the check."""
    bad = dataclasses.replace(_ctrl("ft_ppi_sim"), discretization="explicit")
    lie = {"format": 1, "report": {"cases": 1, "horizon_s": 2.0, "period_s": 1e-3,
                                   "elapsed_s": 0.1, "worst_final_abs_x1_m": 0.0,
                                   "worst_settling_s": 0.05, "warnings": []}}
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / f"{prearm_cache.key(bad, pc, 1e-3, 2.0)}.json").write_text(json.dumps(lie))
    root = tmp_path / "cache"
    root.mkdir()
    if how == "writable by others":
        theirs.chmod(0o777)
        theirs.rename(root / "prearm")
    else:
        (root / "prearm").symlink_to(theirs)
    for _ in range(2):
        with pytest.raises(PrearmError, match="diverged"):
            prearm_cache.cached_check(bad, pc, 1e-3, root=root)
    assert len(calls) == 2  # checked each time: nothing read, nothing written there


def test_a_cache_that_cannot_be_written_costs_only_the_time(tmp_path, pc, calls):
    root = tmp_path / "ro"
    root.mkdir()
    (root / "prearm").write_text("a file where the directory would be")
    cc = _ctrl("ppi_tuned")
    assert prearm_cache.cached_check(cc, pc, 1e-3, root=root).cases > 1
    assert prearm_cache.cached_check(cc, pc, 1e-3, root=root).cases > 1
    assert len(calls) == 2


def test_the_cache_is_the_users(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert prearm_cache.cache_root() == tmp_path / "maglev-hil"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert prearm_cache.cache_root() == Path.home() / ".cache" / "maglev-hil"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
