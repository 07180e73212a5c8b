"""The README's example for a user's own linear affine system runs and does what it says."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_example_learns_the_unmodelled_force(capsys):
    blocks = _python_blocks()
    assert len(blocks) == 1
    namespace: dict[str, object] = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)
    traj, ctrl = namespace["traj"], namespace["ctrl"]
    # Offset-free: the learned z cancels the unmodelled 0.01 m/s per step.
    assert abs(traj.x_true[-1, 0] - 1.0) < 5e-3  # type: ignore[attr-defined]
    assert abs(ctrl.beta[0] - 0.01) < 1e-3  # type: ignore[attr-defined]
    assert np.all(traj.info["status"] == "optimal")  # type: ignore[attr-defined]


def test_readme_example_is_the_example_file():
    """The README shows examples/own_system.py (run by tests/test_examples.py) as it is."""
    example = (README.parent / "examples" / "own_system.py").read_text()
    (block,) = _python_blocks()
    assert block.strip() in example
