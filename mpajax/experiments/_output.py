"""What an experiment leaves in its --out-dir: NAME.npz (its arrays), NAME.png (its figure) and NAME.txt
(its summary, also printed), the same for every experiment."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

__all__ = ["write_outputs"]


def write_outputs(out_dir: Path, name: str, arrays: dict, draw, lines: list[str]) -> None:
    """Write OUT_DIR/NAME.npz from ``arrays``, NAME.png by ``draw(path)``, NAME.txt from ``lines``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / f"{name}.npz", **arrays)
    draw(out_dir / f"{name}.png")
    (out_dir / f"{name}.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {out_dir}/{name}.npz, {name}.png, {name}.txt", file=sys.stderr)
