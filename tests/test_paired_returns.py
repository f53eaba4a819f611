"""benchmarks/paired_returns.py: two arms of evaluation summaries pooled and paired per seed."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location("paired_returns", Path(__file__).parents[1] / "benchmarks" / "paired_returns.py")
paired_returns = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paired_returns)


def summary(path, returns, first_seed=0, success=True):
    episodes = [{"seed": first_seed + i, "discounted_return": r, "success": success, "steps": 10 + i}
                for i, r in enumerate(returns)]
    path.write_text(json.dumps({"per_episode": episodes}))
    return str(path)


def test_arms_are_pooled_and_paired_on_their_common_seeds(tmp_path, capsys):
    a = [summary(tmp_path / "a0.json", [1.0, 2.0, 3.0]), summary(tmp_path / "a3.json", [4.0], first_seed=3)]
    b = [summary(tmp_path / "b.json", [0.0, 2.0, 2.0, 5.0, 9.0], success=False)]
    out = tmp_path / "out.json"
    result = paired_returns.main(["--a", *a, "--b", *b, "--json", str(out)])
    assert result["a"]["episodes"] == 4 and result["a"]["success_rate"] == 1.0 and result["a"]["return_mean"] == 2.5
    assert result["b"]["episodes"] == 5 and result["b"]["success_rate"] == 0.0
    differences = [1.0, 0.0, 1.0, -1.0]  # seeds 0-3; seed 4 is only in B
    assert result["paired"]["seeds"] == 4 and result["paired"]["difference_mean"] == pytest.approx(0.25)
    sd = math.sqrt(sum((d - 0.25) ** 2 for d in differences) / 3)
    assert result["paired"]["difference_se"] == pytest.approx(sd / 2)
    assert json.loads(out.read_text()) == result
    assert "A - B per seed: +0.25 +- 0.48 over 4 seeds" in capsys.readouterr().out


def test_bad_arms_are_refused_with_what_to_fix(tmp_path):
    a = summary(tmp_path / "a.json", [1.0, 2.0])
    with pytest.raises(SystemExit, match="seed 0 is already in this arm"):
        paired_returns.main(["--a", a, a, "--b", a])
    with pytest.raises(SystemExit, match="no such file"):
        paired_returns.main(["--a", str(tmp_path / "missing.json"), "--b", a])
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit, match="not a voila evaluate summary"):
        paired_returns.main(["--a", str(tmp_path / "bad.json"), "--b", a])
    with pytest.raises(SystemExit, match="share 0 seeds"):
        paired_returns.main(["--a", a, "--b", summary(tmp_path / "c.json", [1.0, 2.0], first_seed=10)])
