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


# -- issue 17: render --potential in bounded memory ---------------------------------------------
def _crowded_map(count: int) -> object:
    import numpy as np

    from iapf_gym.scenario import Obstacle, Scenario

    rng = np.random.default_rng(3)
    centers = rng.uniform((1.0, 1.0), (49.0, 39.0), size=(count, 2))
    keep = (np.hypot(*(centers - (0.6, 0.6)).T) > 0.6) & (np.hypot(*(centers - (49.4, 39.4)).T)
                                                           > 0.6)
    return Scenario(name="crowded", size=(50.0, 40.0), robot_radius=0.2, start=(0.6, 0.6),
                    goal=(49.4, 39.4),
                    obstacles=tuple(Obstacle(center=(float(x), float(y)), radius=0.05)
                                    for x, y in centers[keep]))


def test_the_potential_is_evaluated_in_bounded_blocks_to_the_same_bits(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """2,000 obstacles took 4.9 GB (one (points, obstacles) block); now blocks of at most
    POTENTIAL_CHUNK pairs, and the very same numbers as one call on the whole grid."""
    import numpy as np

    from agents.evaluation import plotting
    from agents.planners.apf import APFParams, PotentialField

    largest: list[int] = []
    whole = PotentialField.potential

    def counted(self: PotentialField, points: np.ndarray) -> np.ndarray:
        largest.append(int(np.prod(np.shape(points)[:-1])) * (len(self.circles) + 4))
        return whole(self, points)

    monkeypatch.setattr(PotentialField, "potential", counted)
    plotting.potential_grid(_crowded_map(2000), cells=200)
    assert len(largest) > 1 and max(largest) <= plotting.POTENTIAL_CHUNK
    # the same bits as the whole grid at once (small enough here to take whole)
    scenario = _crowded_map(300)
    field = PotentialField(np.asarray(scenario.goal), scenario.known_static_obstacles(),
                           scenario.robot_radius, APFParams(), np.asarray(scenario.size))
    grid = np.stack(np.meshgrid(np.linspace(0.0, 50.0, 80), np.linspace(0.0, 40.0, 64)), axis=-1)
    reference = whole(field, grid)
    for chunk in (1, 5000, 1 << 16, 1 << 30):  # one row per block, several, one block
        monkeypatch.setattr(plotting, "POTENTIAL_CHUNK", chunk)
        assert np.array_equal(plotting.potential_grid(scenario, cells=80), reference)
