"""The checked-in specs of studies/: each loads with its trial count, and they say what the thesis ran."""

from __future__ import annotations

from pathlib import Path

import pytest

from teamgail.analysis.claims import read_toml
from teamgail.experiment.config import resolve, to_dict
from teamgail.experiment.spec import load_spec

STUDIES = Path(__file__).resolve().parents[2] / "studies"
FIVE = {0, 1, 2, 3, 4}
SEEDS = {
    "table2": {0},
    "unbiased": FIVE,
    "unbiased_5x5": FIVE,
    "lfd_central": {0},
    "quickstart_seeds": FIVE,
    "termination_bias": FIVE,
    "claims_seeds": FIVE,
    "control_fc5": FIVE,
    "truncation_fc10": {0},
    "reward_std_fc10": {0},
    "unbiased_lr_decay": FIVE,
    "unbiased_budget": FIVE,
}
"""The specs whose seeds are not the thesis' three."""


@pytest.mark.parametrize(
    ("name", "trials"),
    [
        ("fig2", 36),
        ("fig3", 72),
        ("fig4", 45),
        ("fig5", 30),
        ("fig6", 54),
        ("table2", 9),
        ("grid", 864),
        ("disc_lr", 18),
        ("disc_lr_10x10", 6),
        ("control", 9),
        ("policy_lr", 9),
        ("reward", 9),
        ("absorbing", 45),
        ("pretrain_lr", 9),
        ("kl_stop", 18),
        ("grid-easy", 108),
        ("engine_check", 6),
        ("disc_schedule", 6),
        ("channel", 108),
        ("channel_pcp5", 9),
        ("channel_fc5", 3),
        ("unbiased", 20),
        ("unbiased_5x5", 20),
        ("quickstart_seeds", 10),
        ("termination_bias", 20),
        ("claims_seeds", 15),
        ("disc_schedule_500", 6),
        ("disc_schedule_5x5", 6),
        ("disc_schedule_biased", 6),
        ("control_fc5", 5),
        ("unbiased_regularisers", 18),
        ("disc_schedule_1e3", 6),
        ("reconstruction_sum", 6),
        ("lfd_central", 6),
        ("unbiased_levers", 12),
        ("unbiased_lr_decay", 10),
        ("truncation_fc10", 1),
        ("unbiased_segments", 6),
        ("unbiased_history", 6),
        ("unbiased_budget", 15),
        ("reward_std_fc10", 1),
        ("unbiased_local", 6),
        ("unbiased_lr_decay_fc5", 3),
        ("unbiased_budget_2000", 6),
        ("engine_check_flat", 6),
        ("precision_check", 6),
    ],
)
def test_checked_in_specs_validate(tmp_path: Path, name: str, trials: int) -> None:
    spec = load_spec(STUDIES / f"{name}.toml", results=tmp_path)
    assert len(spec.trials) == trials
    seeds = {t.seed for t in spec.trials}
    assert seeds == SEEDS.get(name, {0, 1, 2})


def test_every_checked_in_spec_is_validated_above() -> None:
    marks = next(m for m in test_checked_in_specs_validate.pytestmark if m.name == "parametrize")
    not_specs = {"report", "claims"}  # `teamgail report`'s tables and the thesis' claims
    assert {name for name, _ in marks.args[1]} == {p.stem for p in STUDIES.glob("*.toml")} - not_specs


def test_fig_specs_encode_the_thesis_settings(tmp_path: Path) -> None:
    fig2 = load_spec(STUDIES / "fig2.toml", results=tmp_path)
    assert {t.variant for t in fig2.trials} == {"ours", "comm-lfd", "rl", "nocomm-lfd"}
    assert all(resolve(t.config).imitation.bc == "none" and t.config.iterations == 500 for t in fig2.trials)
    fig3 = [resolve(t.config) for t in load_spec(STUDIES / "fig3.toml", results=tmp_path).trials]
    assert all(c.online_bc_weight > 0 and c.iterations == 200 for c in fig3)
    fig4 = [resolve(t.config) for t in load_spec(STUDIES / "fig4.toml", results=tmp_path).trials]
    assert {c.imitation.discriminator for c in fig4} == {"local", "central", "mixed"}
    assert all(c.online_bc_weight == 0 for c in fig4)
    fig6 = [resolve(t.config) for t in load_spec(STUDIES / "fig6.toml", results=tmp_path).trials]
    assert all(c.online_bc_weight > 0 for c in fig6 if c.imitation.bc == "online")


def test_thesis_specs_reuse_fig2s_runs_of_the_same_config() -> None:
    """fig4's mixed, fig5's reconstruction, fig6's bc-none and absorbing's log-d arms on pp-5x5 are fig2's ours."""
    fig2 = {
        (dict(t.point)["env"], t.seed): t.config for t in load_spec(STUDIES / "fig2.toml").trials if t.variant == "ours"
    }
    for name, arm in [("fig4", "mixed"), ("fig5", "reconstruction"), ("fig6", "bc-none"), ("absorbing", "log-d")]:
        spec = load_spec(STUDIES / f"{name}.toml")
        assert spec.trials[0].reuse and spec.trials[0].reuse[0].name == "fig2"
        same = [t for t in spec.trials if t.variant == arm and dict(t.point)["env"] == "pp-5x5"]
        assert len(same) == 3
        for t in same:
            ours = fig2[("pp-5x5", t.seed)]
            assert ours.method == "ours" and to_dict(resolve(t.config)) == to_dict(resolve(ours)), (name, t.label)


def test_report_figures_name_only_existing_specs_envs_and_lines(tmp_path: Path) -> None:
    """A typo in report.toml's figures would silently drop a panel or a line (they are filtered to what exists)."""
    specs = {}
    for path in STUDIES.glob("*.toml"):
        if path.name in ("report.toml", "claims.toml"):
            continue
        spec = load_spec(path, results=tmp_path)
        if spec.kind == "train":
            specs[spec.name] = spec
    for fig in read_toml(STUDIES / "report.toml")["figure"]:
        if "runs" in fig:
            continue
        assert set(fig["specs"]) <= set(specs), fig["name"]
        trials = [t for name in fig["specs"] for t in specs[name].trials]
        assert set(fig.get("envs", [])) <= {t.config.env for t in trials}, fig["name"]
        labels = {" ".join([t.variant, *(f"{k}={v}" for k, v in t.point if k != "env")]) for t in trials}
        assert set(fig.get("lines", [])) <= labels, fig["name"]
