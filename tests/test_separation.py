"""Issue 13's stress criterion (quadrl.eval.separation): the cells at the hardest levels, the
levels below the fully learned policy's interval, what `quadrl stress` records and prints, and
the one-line errors of its command."""

from __future__ import annotations

import json
import math

import pytest

from quadrl.cli import main
from quadrl.eval.separation import main as separation_main
from quadrl.eval.separation import separation, separation_rows, separations
from quadrl.eval.stress import wilson

TESTS = 200


def _rows(rates: dict[str, dict[str, list[float]]], levels: dict[str, list[float]]) -> list[dict]:
    """Stress rows of the given success rates (controller -> axis -> one rate per level), with
    Wilson intervals at 200 tests as `quadrl stress` writes them."""
    rows = []
    for controller, axes in rates.items():
        for axis, values in axes.items():
            for level, rate in zip(levels[axis], values):
                lo, hi = (float("nan"),) * 2 if math.isnan(rate) else wilson(round(rate * TESTS), TESTS)
                rows.append({"controller": controller, "axis": axis, "level": level, "success_rate": rate,
                             "ci_low": lo, "ci_high": hi})
    return rows


LEVELS = {"latency": [0, 1, 2, 3], "motor_fault": [1.0, 0.8, 0.5, 0.3]}


def _suite(new_latency, new_fault):
    return _rows({
        "fully-learned": {"latency": [0.97, 0.95, 0.80, 0.00], "motor_fault": [0.97, 0.97, 0.77, 0.47]},
        "cascade": {"latency": [0.96, 0.94, 0.10, 0.00], "motor_fault": [0.96, 0.94, 0.70, 0.17]},
        "pose-pid": {"latency": [0.67, 0.00, 0.00, 0.00], "motor_fault": [0.67, 0.56, 0.21, 0.00]},
        "new": {"latency": new_latency, "motor_fault": new_fault},
    }, LEVELS)


def test_cells_are_the_two_last_levels_against_the_best_peer():
    result = separation(_suite([0.98, 0.98, 0.90, 0.10], [0.95, 0.95, 0.86, 0.57]), "new")
    cells = {(c["axis"], c["level"]): c for c in result["cells"]}
    assert set(cells) == {("latency", 2), ("latency", 3), ("motor_fault", 0.5), ("motor_fault", 0.3)}
    assert cells[("latency", 2)]["met"] and cells[("latency", 2)]["best_peer"] == "fully-learned"  # 90 vs 80
    assert cells[("latency", 3)]["met"]  # 10 vs 0: exactly the margin counts
    assert not cells[("motor_fault", 0.5)]["met"]  # 86 vs 77: 9 points
    assert cells[("motor_fault", 0.3)]["met"]  # 57 vs 47, although 0.57 - 0.47 < 0.1 in binary floating point
    assert (result["met"], result["cells_total"]) == (3, 4)


def test_below_the_reference_means_below_its_interval():
    result = separation(_suite([0.98, 0.90, 0.80, 0.00], [0.97, 0.95, 0.60, 0.44]), "new")
    below = {(b["axis"], b["level"]) for b in result["below_reference"]}
    # 0.90 against 0.95 (interval from 0.91): below; 0.44 against 0.47 (from 0.40): within it;
    # 0.60 against 0.77 (from 0.71): below; 0 against 0 (Wilson's 0 is 0 up to rounding): not below.
    assert below == {("latency", 1), ("motor_fault", 0.5)}


def test_a_cell_whose_best_peer_is_within_the_margin_of_every_test_is_out_of_reach():
    """A rate is a share of the feasible tests, so where the best peer flies more than 90% of them
    no controller can be 10 points above it: the cell says so, and the summary names it."""
    from quadrl.eval.separation import summary_lines

    rows = _suite([0.98, 0.98, 0.90, 0.10], [1.0, 1.0, 1.0, 1.0])
    fl = next(r for r in rows if (r["controller"], r["axis"], r["level"]) == ("fully-learned", "motor_fault", 0.3))
    fl["success_rate"] = 0.905
    result = separation(rows, "new")
    cells = {(c["axis"], c["level"]): c for c in result["cells"]}
    assert not cells[("motor_fault", 0.3)]["attainable"] and not cells[("motor_fault", 0.3)]["met"]  # 100 vs 90.5
    assert cells[("motor_fault", 0.5)]["attainable"] and cells[("motor_fault", 0.5)]["met"]  # 100 vs 77: in reach
    assert (result["met"], result["cells_attainable"], result["cells_total"]) == (3, 3, 4)
    assert ("out of any controller's reach (the best within 10 points of 100%, or no feasible test): motor_fault 0.3 (best 90%)"
            in summary_lines(result)[0])
    for r in rows:  # a level where every test was infeasible: no rate, so no claim either way
        if (r["axis"], r["level"]) == ("motor_fault", 0.3):
            r["success_rate"] = float("nan")
    assert summary_lines(separation(rows, "new"))[0].endswith("motor_fault 0.3 (no feasible test)")
    assert "reach" not in summary_lines(separation(_suite([0.98] * 4, [0.95] * 4), "new"))[0]


def test_infeasible_levels_and_missing_peers():
    rows = _suite([0.98, 0.98, float("nan"), 0.10], [0.95, 0.95, 0.86, 0.57])
    result = separation(rows, "new")
    cell = next(c for c in result["cells"] if (c["axis"], c["level"]) == ("latency", 2))
    assert not cell["met"]  # no rate, no claim
    assert separation([r for r in rows if r["controller"] != "cascade"], "new") is None
    assert separation(rows, "absent") is None
    assert set(separations(rows)) == {"new"}  # the peers are not compared with themselves


def test_table_rows_group_levels_by_axis():
    (row,) = separation_rows(_suite([0.98, 0.90, 0.90, 0.10], [0.95, 0.95, 0.86, 0.57]), {"new": "New one"})
    values = list(row.values())
    assert values[0] == "New one"
    assert values[1] == "3 of 4: latency 2, 3; motor_fault 0.3"
    assert values[2] == "latency 1"


def test_stress_records_and_prints_it(tmp_path, capsys):
    out = tmp_path / "suite"
    code = main(["stress", "--controllers", "fully-learned", "cascade", "pose-pid", "hover", "--axes", "latency",
                 "--levels", "latency=0,1,3", "--tests", "4", "--out", str(out), "--quiet", "--workers", "1"])
    assert code == 0
    meta = json.loads((out / "stress.json").read_text())
    hover = meta["separation"]["hover"]
    assert [(c["axis"], c["level"]) for c in hover["cells"]] == [("latency", 1), ("latency", 3)]
    assert hover["met"] == 0  # open loop never completes the course
    printed = capsys.readouterr().out
    assert "hover: 0 of 2 cells" in printed and "hover: below fully-learned" in printed
    assert separation_main([str(out / "stress.csv"), "--controller", "hover"]) == 0
    assert "hover: 0 of 2 cells" in capsys.readouterr().out


def test_command_errors_are_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        separation_main([str(tmp_path / "missing.csv")])
    assert e.value.code == 2
    assert "missing.csv does not exist; run `quadrl stress --out" in capsys.readouterr().err
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n")
    with pytest.raises(SystemExit):
        separation_main([str(foreign)])
    assert "is not a stress.csv of `quadrl stress`" in capsys.readouterr().err
    peers_only = tmp_path / "peers.csv"
    peers_only.write_text("controller,axis,level,success_rate,ci_low,ci_high\nfully-learned,latency,0,1,0.9,1\n")
    with pytest.raises(SystemExit):
        separation_main([str(peers_only), "--controller", "adaptive"])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--controller 'adaptive': needs it and fully-learned, cascade, pose-pid" in err


def test_peers_from_another_run_of_the_same_protocol(tmp_path, capsys):
    """A controller flown alone is compared with the peers of another run, as if flown beside
    them; another seed or ladder, or a run without its stress.json, is one line."""
    common = ["--axes", "latency", "--levels", "latency=0,1,3", "--tests", "4", "--quiet", "--workers", "1"]
    both, alone = tmp_path / "both", tmp_path / "alone"
    assert main(["stress", "--controllers", "fully-learned", "cascade", "pose-pid", "hover", "--out", str(both), *common]) == 0
    assert main(["stress", "--controllers", "hover", "--out", str(alone), *common]) == 0
    capsys.readouterr()
    assert separation_main([str(both / "stress.csv"), "--controller", "hover"]) == 0
    together = capsys.readouterr().out
    assert separation_main([str(alone / "stress.csv"), "--controller", "hover", "--peers-from", str(both / "stress.csv")]) == 0
    assert capsys.readouterr().out == together and "hover: 0 of 2 cells" in together
    with pytest.raises(SystemExit) as e:
        separation_main([str(alone / "stress.csv"), "--controller", "hover"])  # alone it has no peers
    assert e.value.code == 2

    meta = json.loads((both / "stress.json").read_text())
    edits = {"seed": lambda m: m["config"].update(seed=1), "ladder": lambda m: m["ladders"].update(latency=[0, 1, 4]), "bare": None}
    expected = {"seed": "seed = 1 there but 0 in", "ladder": "the latency ladder is 0, 1, 4 there but 0, 1, 3 in",
                "bare": "stress.json does not exist: --peers-from needs both runs'"}
    for name, edit in edits.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "stress.csv").write_text((both / "stress.csv").read_text())
        if edit is not None:
            changed = json.loads(json.dumps(meta))
            edit(changed)
            (tmp_path / name / "stress.json").write_text(json.dumps(changed))
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            separation_main([str(alone / "stress.csv"), "--peers-from", str(tmp_path / name / "stress.csv")])
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.count("\n") == 1 and expected[name] in err, err
