"""Tables from the probe scripts' committed JSON outputs (results/*.json): channel content, action use, BC-only teams.

The scripts (studies/channel_content.py, action_use.py, pretrain_probe.py) need checkpoints,
which are not committed; their outputs are. These tables read those files only, one row per
source run (or team) as the script recorded it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from teamgail.errors import TeamGailError


def _load(results: Path, name: str) -> dict[str, Any]:
    path = results / name
    if not path.is_file():
        raise TeamGailError(f"{path} does not exist; run the probe script named beside its table.")
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def channel_table(results: Path, table: dict[str, Any]) -> str:
    """R² and error of decoding the target's position from the messages, against from the speakers' positions."""
    lines = [
        "| messages of | R², all steps: messages / positions | R² after a sighting: messages / positions "
        "| error after a sighting: messages / positions (chance) |",
        "|---|---|---|---|",
    ]
    for name in table["files"]:
        data = _load(results, name)
        for row in data["rows"]:
            m, p = row["messages"], row["positions"]
            lines.append(
                f"| {row['source']} | {m['r2']:.2f} / {p['r2']:.2f} | {m['r2_seen']:.2f} / {p['r2_seen']:.2f} "
                f"| {m['error_seen']:.2f} / {p['error_seen']:.2f} ({m['chance_error_seen']:.2f}) |"
            )
    return "\n".join(lines) + "\n"


def action_table(results: Path, table: dict[str, Any]) -> str:
    """Per team: episodes finished, the blind class's special action (extinguish / capture) and where it ends."""
    classes = table["classes"]  # [sighted, blind]: the on_target_at_end_<class> keys
    lines = [
        f"| team | steps per episode | finished | special action, share of steps | of those, on target "
        f"| on target per episode | {classes[0]} on target at the end | {classes[1]} on target at the end |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in table["files"]:
        for row in _load(results, name)["rows"]:
            lines.append(
                f"| {row['team']} | {row['mean_steps']:.2f} | {100 * row['success']:.1f} % "
                f"| {100 * row['special']:.1f} % | {100 * row['on_target']:.1f} % "
                f"| {row['presses_on_target_per_episode']:.2f} | {row[f'on_target_at_end_{classes[0]}']:.2f} "
                f"| {row[f'on_target_at_end_{classes[1]}']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def pretrained_table(results: Path, table: dict[str, Any]) -> str:
    """A team cloned from demonstrations alone (BC pretraining), played before any online update."""
    lines = [
        "| env | method | steps per episode | finished | final BC loss |",
        "|---|---|---|---|---|",
    ]
    for name in table["files"]:
        data = _load(results, name)
        ev = data["pretrained_eval"]
        lines.append(
            f"| {data['env']} | {data['method']} | {ev['eval_mean_steps']:.2f} | {100 * ev['eval_success_rate']:.0f} % "
            f"| {data['bc_loss_per_epoch'][-1]:.3f} |"
        )
    return "\n".join(lines) + "\n"


MAKERS = {"channel": channel_table, "action-use": action_table, "pretrained": pretrained_table}
"""Table kinds of studies/report.toml that read probe outputs."""
