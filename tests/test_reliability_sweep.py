"""Sweeps: names that cannot leave the output directory, a grid too large refused at once (with an override),
an unreachable --scheduler leaves nothing behind.  See docs/reliability.md."""

import json
import subprocess
import sys

import pytest

from beadpress.study import sweep as bsw

TINY = """[base.packing]
cells = 1
[base.output]
identify = false
[base.loading]
max_steps = 200
[grid]
"packing.lattice" = ["sc"]
"""


@pytest.mark.parametrize("name,expect", [("../../x", "..-..-x"), ("/tmp/abs", "-tmp-abs"), ("..", "--"),
                                         (".", "-"), ("a\nb", "a-b"), ("ok-name_1.2", "ok-name_1.2")])
def test_sweep_name_is_one_safe_directory_name(tmp_path, monkeypatch, name, expect):
    f = tmp_path / "s.toml"
    f.write_text("[sweep]\nname = " + json.dumps(name) + "\n" + TINY)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    r = bsw.run_sweep(f, workers=0)
    assert r["out"] == bsw.Path("sweeps") / expect
    made = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_dir())
    assert all(m == "work" or m.startswith("work/sweeps") for m in made), made
    assert (work / "sweeps" / expect / "sweep.toml").exists()


@pytest.mark.parametrize("name", ["", 5, ["a"]])
def test_bad_sweep_name_is_refused(tmp_path, name):
    f = tmp_path / "s.toml"
    f.write_text("[sweep]\nname = " + json.dumps(name) + "\n" + TINY)
    with pytest.raises(bsw.SweepError, match=r"\[sweep\] name"):
        bsw.run_sweep(f, out=tmp_path / "o", workers=0)
    assert not (tmp_path / "o").exists()


def test_a_million_grid_points_is_refused_at_once_with_an_override(tmp_path):
    seeds = ", ".join(str(i) for i in range(1000))
    steps = ", ".join(str(i + 1) for i in range(1000))
    f = tmp_path / "big.toml"
    f.write_text(f'[grid]\n"packing.seed" = [{seeds}]\n"loading.max_steps" = [{steps}]\n')
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "beadpress.cli", "sweep", str(f), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert "1000000 points" in lines[0] and "max_points = 1000000" in lines[0]
    assert not out.exists()
    f.write_text("[sweep]\nmax_points = 2\n" + TINY.replace('["sc"]', '["sc", "bcc", "fcc"]'))
    with pytest.raises(bsw.SweepError, match="3 points, more than the limit of 2"):
        bsw.expand(bsw.load_sweep(f))
    f.write_text("[sweep]\nmax_points = 3\n" + TINY.replace('["sc"]', '["sc", "bcc", "fcc"]'))
    assert len(bsw.expand(bsw.load_sweep(f))) == 3


@pytest.mark.parametrize("bad", ["max_points = 0", "max_points = true", "nmae = 'x'"])
def test_bad_sweep_table(tmp_path, bad):
    f = tmp_path / "s.toml"
    f.write_text(f"[sweep]\n{bad}\n" + TINY)
    with pytest.raises(bsw.SweepError, match=r"\[sweep\]"):
        bsw.expand(bsw.load_sweep(f))


@pytest.mark.parametrize("probe", [True, False], ids=["refused-at-once", "distributed-timeout"])
def test_dead_scheduler_leaves_no_half_made_directory(tmp_path, monkeypatch, capsys, probe):
    monkeypatch.setattr(bsw, "CONNECT_TIMEOUT", 2.0)
    if not probe:  # the path where distributed itself gives up (e.g. a host that drops packets)
        monkeypatch.setattr(bsw, "_probe", lambda scheduler, timeout=None: None)
    f = tmp_path / "s.toml"
    f.write_text(TINY)
    out = tmp_path / "new" / "deeper" / "sw"
    rc = bsw.main([str(f), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot connect" in err[0], err
    assert not (tmp_path / "new").exists()
    # an existing sweep directory is left as it was
    done = tmp_path / "done"
    assert bsw.run_sweep(f, out=done, workers=0)["failed"] == []
    before = sorted(p.relative_to(done).as_posix() for p in done.rglob("*"))
    f.write_text(TINY.replace('["sc"]', '["sc", "bcc"]'))
    assert bsw.main([str(f), "--out", str(done), "--scheduler", "tcp://127.0.0.1:1", "--quiet"]) == 2
    after = sorted(p.relative_to(done).as_posix() for p in done.rglob("*"))
    assert [a for a in after if a != "sweep.toml"] == [b for b in before if b != "sweep.toml"]
