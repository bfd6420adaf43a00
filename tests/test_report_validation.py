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


def test_redq_and_crossq_are_sides_of_sacs_row_against_sb3s_sac() -> None:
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
    assert table.data[["algo", "side", "verdict"]].values.tolist() == [
        ["sac", "redq", "within the peer's interval"], ["sac", "crossq", "better"]]
    assert list(table.display["algorithm"]) == ["SAC (REDQ, TorchRL loss)",
                                               "SAC (CrossQ, TorchRL loss)"]
