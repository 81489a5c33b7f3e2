"""results.md's section on the seed paper's claims: the paper's direction per configuration and motion, ours
from the Welch interval of the judge and own rewards, and how they stand, on hand-made run results."""
from pathlib import Path

from learner.app.experiments.grid import load_grid
from learner.app.experiments.paper_claims import our_direction, paper_claims_markdown, paper_direction, verdict

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"


def test_directions_and_verdicts():
    assert paper_direction(1.35, 1.02) == "higher" and paper_direction(0.55, 0.54) == "the same"
    assert paper_direction(0.90, 1.02) == "lower"
    assert our_direction(0.2, 0.1) == "higher" and our_direction(-0.2, 0.1) == "lower"
    assert our_direction(0.05, 0.1) == "the same" and our_direction(0.05, float("nan")) == "higher (no interval)"
    assert verdict("higher", "higher") == "agrees with the paper"
    assert verdict("higher", "the same").startswith('does not confirm the paper\'s "higher"')
    assert verdict("the same", "lower") == 'differs from the paper\'s "the same"'
    assert verdict("higher", "lower") == 'goes the opposite way to the paper\'s "higher"'
    assert verdict("higher", "higher (no interval)") == 'cannot test the paper\'s "higher" (one seed a side: no interval)'


def _result(judge: float, own: float) -> dict:
    return {"judge": {"reward": judge}, "eval": {"disc_reward": own}}


def test_the_section_answers_each_claim_per_motion_from_the_runs():
    grid = load_grid(PAPER, "paper")
    judge = {("baseline", "walk"): 0.30, ("run3", "walk"): 0.50,  # the paper's higher: agrees
             ("baseline", "jog"): 0.30, ("run3", "jog"): 0.30,  # the paper's higher: not confirmed
             ("baseline", "run"): 0.30, ("run3", "run"): 0.40,  # the paper's same: differs
             ("run1", "run"): 0.10}  # the paper's higher (1.39 against 0.54): the opposite
    results = {}
    for spec in grid.runs:
        value = judge.get((spec.configuration, spec.motion))
        if value is not None:
            results[spec.name] = _result(value + 0.01 * spec.seed, 0.4 + 0.01 * spec.seed)
    text = "\n".join(paper_claims_markdown(grid, results))
    walk, jog, run = (text[text.index(f"**{m}**"):] for m in ("walk", "jog", "run"))
    assert ("`run3` (= `run4`): the paper 1.35 against 1.02 (+32 %, higher); here judge reward 0.510 ± 0.025 "
            "against 0.310 ± 0.025, difference +0.200 ± 0.023 (+65 %; 3 and 3 seeds): higher, which agrees with "
            "the paper") in walk
    assert "own discriminator's reward 0.410 ± 0.025 against 0.410 ± 0.025, difference +0.000" in walk
    assert 'the paper 1.18 against 1.01 (+17 %, higher); here judge reward 0.310 ± 0.025 against 0.310 ± 0.025' in jog
    assert 'the same, which does not confirm the paper\'s "higher"' in jog.split("**run**")[0]
    assert "the paper 0.55 against 0.54 (+2 %, the same)" in run and 'differs from the paper\'s "the same"' in run
    assert "`run1`: the paper 1.39 against 0.54 (+157 %, higher); here judge reward 0.110" in run
    assert 'goes the opposite way to the paper\'s "higher"' in run
    # run 2 has no walk figure in the paper; run 1 on walk has no finished runs here
    assert "`run2`" not in walk.split("**jog**")[0]
    assert "`run1`: the paper 0.90 against 1.02 (-12 %, lower); here no finished runs yet." in walk
    # configurations without a paper figure (the fixed-style control) and aliases get no line of their own
    assert "`fixed-style`" not in text and "- `run4`" not in text


def test_no_section_without_a_baseline_figure():
    grid = load_grid(Path(__file__).resolve().parents[1] / "experiments" / "frontier.toml", "cpu")
    assert paper_claims_markdown(grid, {}) == []
