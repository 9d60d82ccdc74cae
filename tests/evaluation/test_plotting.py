"""The success-against-difficulty figure: one panel per metric, the binned rates drawn."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.evaluation.plotting import policy_label, success_vs_difficulty
from agents.evaluation.stats import DIFFICULTY_AXES


def records() -> list[dict]:
    """Ten scenarios; ``apf`` wins the five least tortuous, the PPO model every other one."""
    made = []
    for k in range(10):
        difficulty = {key: 0.0 for key in DIFFICULTY_AXES}
        difficulty.update(tortuosity=1.0 + k / 10, narrowest_passage=0.5 + k / 20,
                          mover_density=0.0 if k < 8 else 0.01 * k)
        for policy, won in (("apf", k < 5), ("ppo:models/net.zip", k % 2 == 0)):
            made.append({"policy": policy, "scenario": "suite", "seed": k, "success": won,
                         "difficulty": difficulty})
    return made


def test_one_panel_per_metric_with_the_binned_rates(tmp_path: Path) -> None:
    figure = success_vs_difficulty(records(), bins=5)
    panels = [ax for ax in figure.axes if ax.get_visible()]
    assert [ax.get_xlabel() for ax in panels] == list(DIFFICULTY_AXES.values())
    tortuosity = panels[0]
    apf, ppo = tortuosity.containers  # one errorbar per policy, in order of appearance
    assert list(apf.lines[0].get_ydata()) == pytest.approx([100, 100, 50, 0, 0])
    assert list(ppo.lines[0].get_ydata()) == pytest.approx([50] * 5)
    labels = [tick.get_text() for tick in tortuosity.get_xticklabels()]
    assert labels == ["1.0-1.1\n(2)", "1.2-1.3\n(2)", "1.4-1.5\n(2)", "1.6-1.7\n(2)",
                      "1.8-1.9\n(2)"]
    movers = panels[list(DIFFICULTY_AXES).index("mover_density")]
    # one decimal would print the second bin as "0.1-0.1": two tell its ends apart
    assert [tick.get_text() for tick in movers.get_xticklabels()] == ["0.00\n(8)",
                                                                       "0.08-0.09\n(2)"]
    (legend,) = figure.legends
    assert [text.get_text() for text in legend.get_texts()] == ["apf", "ppo (net.zip)"]
    out = tmp_path / "plot.png"
    figure.savefig(out, dpi=60)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_panels_and_labels() -> None:
    figure = success_vs_difficulty(records(), axes={"tortuosity": "tortuosity"}, bins=2)
    assert len([ax for ax in figure.axes if ax.get_visible()]) == 1
    assert policy_label("ppo:models/ppo_iapf_nav.zip") == "ppo (ppo_iapf_nav.zip)"
    assert policy_label("ppo-guided:models/ppo_guided.zip") == "ppo-guided (ppo_guided.zip)"
    assert policy_label("rppo:models/ppo_mixture_rppo.zip") == "rppo (ppo_mixture_rppo.zip)"
    assert policy_label("dwa") == "dwa"


def test_every_policy_has_its_own_style_with_several_models() -> None:
    # the benchmark's default: five scripted policies and every shipped model
    learned = ["ppo-guided:models/ppo_guided.zip", "ppo:models/ppo_iapf_nav.zip",
               "ppo:models/ppo_mixture_fs4.zip", "ppo:models/ppo_mixture_rppo.zip"]
    policies = ["apf", "astar", "iapf", "dwa", "apf-rw", *learned]
    made = [{**record, "policy": policy} for record in records()[::2] for policy in policies]
    figure = success_vs_difficulty(made, axes={"tortuosity": "tortuosity"}, bins=2)
    (legend,) = figure.legends
    assert [text.get_text() for text in legend.get_texts()] == [
        "apf", "astar", "iapf", "dwa", "apf-rw", "ppo-guided (ppo_guided.zip)",
        "ppo (ppo_iapf_nav.zip)", "ppo (ppo_mixture_fs4.zip)", "ppo (ppo_mixture_rppo.zip)"]
    panel = next(ax for ax in figure.axes if ax.get_visible())
    styles = [(line.get_color(), line.get_marker())
              for line in (container.lines[0] for container in panel.containers)]
    assert len(styles) == len(policies) and len(set(styles)) == len(policies)
    with pytest.raises(ValueError, match="axes: expected at least one difficulty metric"):
        success_vs_difficulty(records(), axes={})
