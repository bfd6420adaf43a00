"""The validation page (ours vs stable-baselines3) on a tiny real store."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from harness.config import make_config
from harness.training.runner import train
from reports.build import build_report
from reports.validation import verdict


@pytest.mark.parametrize(("ours", "expected"), [
    (-150.0, "within the peer's interval"), (-100.0, "better"), (-300.0, "worse"),
    (float("nan"), "n/a")])
def test_verdict_places_ours_against_the_peers_interval(ours: float, expected: str) -> None:
    assert verdict(ours, -200.0, -120.0) == expected
    assert verdict(ours, -200.0, -120.0, peer_seeds=1).startswith("n/a (one peer seed")


@pytest.mark.slow  # builds a report from trained runs
def test_validation_page_from_ours_and_sb3_runs(store: str, tmp_path: Path) -> None:
    for algo in ("td3", "sb3-td3"):
        for seed in (0, 1):
            config = make_config(algo, "smoke", env="Pendulum-v1", strategy="random",
                                 max_steps=15, seed=seed)
            assert train(config, experiment="val").status == "FINISHED"
    out = tmp_path / "report"
    build_report("val", store, out)
    table = pd.read_csv(out / "validation.csv")
    assert table["algo"].tolist() == ["td3"]
    row = table.iloc[0]
    assert (row["seeds_ours"], row["seeds_sb3"]) == (2, 2)
    assert row["greedy_sb3_lo"] <= row["greedy_sb3"] <= row["greedy_sb3_hi"]
    assert row["wall_s_ours"] > 0 and row["wall_s_sb3"] > 0
    assert row["verdict"] in ("within the peer's interval", "better", "worse")
    assert (out / "validation.png").exists()
    assert "Validation: final greedy return" in (out / "report.md").read_text()


@pytest.mark.slow  # builds a report from trained runs
def test_no_page_without_peer_runs(store: str, tmp_path: Path) -> None:
    config = make_config("td3", "smoke", env="Pendulum-v1", strategy="random", max_steps=15)
    assert train(config, experiment="solo").status == "FINISHED"
    build_report("solo", store, tmp_path / "r")
    assert not (tmp_path / "r" / "validation.csv").exists()


@pytest.mark.slow  # builds a report from a trained run
def test_a_sac_arm_on_pendulum_gets_no_remedies_page_nor_figure_and_the_report_builds(
        store: str, tmp_path: Path) -> None:
    # CrossQ is SAC's remedy arm `crossq`; a random-strategy run is on no remedies page
    # (the page once got tables with no columns and the PDF failed: "max() arg is an
    # empty sequence")
    config = make_config("torchrl-crossq", "smoke", env="Pendulum-v1", strategy="random",
                         max_steps=15)
    assert train(config, experiment="arm").status == "FINISHED"
    out = tmp_path / "r"
    build_report("arm", store, out)
    assert (out / "report.pdf").stat().st_size > 0
    assert not (out / "remedies.csv").exists() and not (out / "fig_remedies.png").exists()


def test_a_population_members_wall_time_is_its_share_of_the_population() -> None:
    from reports.fetch import GridData
    from reports.validation import per_run

    runs = pd.DataFrame([
        {"run_id": "a", "algo": "td3", "seed": 0, "start_time": 0, "end_time": 600_000,
         "population_size": 5, "note": ""},
        {"run_id": "b", "algo": "sb3-td3", "seed": 0, "start_time": 0,
         "end_time": 200_000, "population_size": 1, "note": ""}])
    rows = per_run(GridData("val", runs)).set_index("run_id")
    assert rows.loc["a", "wall_s"] == 120.0  # 600 s shared by 5 members
    assert rows.loc["b", "wall_s"] == 200.0


def test_a_torchrl_loss_is_a_side_of_its_own_against_the_peer() -> None:
    from reports.fetch import GridData
    from reports.metrics import mean_ci
    from reports.validation import per_run, validation_table

    algos = {"sac": "ours", "torchrl-sac": "torchrl", "sb3-sac": "sb3", "torchrl-td3": "torchrl"}
    runs = pd.DataFrame([{"run_id": f"{a}-{s}", "algo": a, "seed": s, "start_time": 0,
                          "end_time": 1000, "population_size": 1, "note": ""}
                         for a in algos for s in (0, 1, 2)])
    rows = per_run(GridData("val", runs)).set_index("run_id")
    assert [rows.loc[f"{a}-0", "side"] for a in algos] == list(algos.values())
    assert set(rows["algo"]) == {"sac", "td3"}  # the prefixes are the sides', not the algos'
    greedy = {"ours": [-150.0, -160.0, -140.0], "sb3": [-155.0, -150.0, -145.0],
              "torchrl": [-400.0, -420.0, -410.0]}
    frame = rows.reset_index()
    frame["greedy"] = [greedy[side][seed] for side, seed in zip(frame["side"], frame["seed"],
                                                                strict=True)]
    table = validation_table(frame)
    # TD3 has a TorchRL side but no peer: no row; SAC gets ours and the TorchRL loss.
    assert table.data[["algo", "side"]].values.tolist() == [["sac", "ours"],
                                                            ["sac", "torchrl"]]
    torchrl = table.data.iloc[1]
    assert torchrl["greedy_ours"] == pytest.approx(mean_ci(greedy["torchrl"])[0])
    assert torchrl["greedy_sb3"] == pytest.approx(-150.0)
    assert torchrl["verdict"] == "worse"
    assert table.display.iloc[1]["algorithm"] == "SAC (TorchRL loss)"


def _runs(algos: dict[str, str], seeds: tuple[int, ...] = (0, 1, 2)) -> pd.DataFrame:
    """The runs table of ``algos`` (algo → the side it is expected on), one run a seed."""
    return pd.DataFrame([{"run_id": f"{a}-{s}", "algo": a, "seed": s, "start_time": 0,
                          "end_time": 1000, "population_size": 1, "note": ""}
                         for a in algos for s in seeds])


def test_redq_and_crossq_are_sides_of_sacs_row_crossq_without_its_peer_has_none() -> None:
    from reports.fetch import GridData
    from reports.validation import per_run, validation_table

    algos = {"sb3-sac": "sb3", "torchrl-redq": "redq", "torchrl-crossq": "crossq"}
    runs = pd.DataFrame([{"run_id": f"{a}-{s}", "algo": a, "seed": s, "start_time": 0,
                          "end_time": 1000, "population_size": 1, "note": ""}
                         for a in algos for s in (0, 1, 2)])
    rows = per_run(GridData("val", runs))
    assert set(rows["algo"]) == {"sac"}
    assert dict(zip(rows["run_id"].str.rsplit("-", n=1).str[0], rows["side"],
                    strict=True)) == algos
    greedy = {"sb3": [-155.0, -150.0, -145.0], "redq": [-151.0, -149.0, -150.0],
              "crossq": [-120.0, -125.0, -130.0]}
    rows["greedy"] = [greedy[s][seed] for s, seed in zip(rows["side"], rows["seed"],
                                                         strict=True)]
    table = validation_table(rows)
    # CrossQ is judged against sb3-crossq alone (not SB3's SAC, which it would beat here)
    assert table.data[["algo", "side", "verdict"]].values.tolist() == [
        ["sac", "redq", "within the peer's interval"], ["sac", "crossq", "n/a (no peer run)"]]
    assert list(table.display["algorithm"]) == [
        "SAC (REDQ, TorchRL loss)", "SAC (CrossQ, TorchRL loss) vs sb3-contrib's CrossQ"]
    crossq = table.display.iloc[1]
    assert (crossq["seeds (ours / SB3)"], crossq["greedy return, SB3"],
            crossq["wall s/run, SB3"]) == ("3 / 0", "no peer run", "n/a")


def test_crossq_is_compared_with_its_own_peer_sb3_crossq(tmp_path: Path) -> None:
    from reports.fetch import GridData
    from reports.metrics import mean_ci
    from reports.tables import fmt_ci
    from reports.validation import page, per_run

    algos = {"sb3-sac": "sb3", "torchrl-crossq": "crossq", "sb3-crossq": "sb3-crossq"}
    runs = _runs(algos)
    greedy = {"sb3": [-300.0, -310.0, -305.0], "crossq": [-151.0, -149.0, -150.0],
              "sb3-crossq": [-155.0, -145.0, -150.0]}

    def frame(last: float) -> pd.DataFrame:  # an episodes' or evaluations' table
        return pd.DataFrame({"return": [last - 100.0, last]})

    data = GridData("val", runs,
                    episodes={r: frame(-200.0) for r in runs["run_id"]},
                    evals={f"{a}-{s}": frame(greedy[side][s]) for a, side in algos.items()
                           for s in (0, 1, 2)})
    rows = per_run(data)
    assert dict(zip(rows["run_id"].str.rsplit("-", n=1).str[0], rows["side"],
                    strict=True)) == algos
    assert set(rows["algo"]) == {"sac"}  # sb3-crossq's runs are a side of SAC's row
    md, section = page(data, tmp_path)
    assert section is not None
    table, curves = section
    assert table.data[["side", "seeds_sb3", "verdict"]].values.tolist() == [
        ["crossq", 3, "within the peer's interval"]]  # vs SB3's SAC it would be "better"
    cell = fmt_ci(*mean_ci(greedy["sb3-crossq"]))
    assert (f"| SAC (CrossQ, TorchRL loss) vs sb3-contrib's CrossQ | 3 / 3 | "
            f"{fmt_ci(*mean_ci(greedy['crossq']))} | {cell} |") in md
    assert [c.label for c in curves["sac"]] == ["CrossQ, TorchRL loss", "SB3",
                                                "sb3-contrib's CrossQ"]
    assert (tmp_path / "validation.png").exists()
    # sb3-crossq's runs alone are a peer: the page is there without SB3's SAC
    alone = runs[runs["algo"] != "sb3-sac"]
    (tmp_path / "b").mkdir()
    md, section = page(GridData("val", alone, data.episodes, data.evals), tmp_path / "b")
    assert section is not None and "| 3 / 3 |" in md
