"""Convert a trusted model's pickled VecNormalize statistics to the JSON form that loads without running code.

    python -m agents.convert_model runs/ppo/final_model            # <stem>_vecnormalize.pkl -> .json
    python -m agents.convert_model logs/ppo/SliderDock-v0_1        # rl-zoo3: SliderDock-v0/vecnormalize.pkl
    python -m agents.convert_model path/to/vecnormalize.pkl        # any VecNormalize.save file

This unpickles the ``.pkl`` (``pickle.load``), which runs any code the file holds: convert only
files you trust. The JSON (:func:`agents.model_io.save_vecnormalize`) is written beside it and
the ``.pkl`` is left in place; after that the model loads without ``--allow-pickle``. The SB3
zip needs no conversion: :func:`agents.model_io.load_ppo_zip` reads it without unpickling.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

from agents.model_io import save_vecnormalize


def stats_pickle(path: str | Path) -> Path:
    """The VecNormalize pickle of ``path``: the file itself, a model stem's ``<stem>_vecnormalize.pkl``, or an
    rl-zoo3 folder's ``<env>/vecnormalize.pkl``."""
    p = Path(path)
    if p.suffix == ".pkl":
        candidates = [p]
    elif p.is_dir():
        candidates = sorted(p.glob("*/vecnormalize.pkl"))
    else:
        stem = p.with_suffix("") if p.suffix == ".zip" else p
        candidates = [stem.with_name(stem.name + "_vecnormalize.pkl"), stem / "vecnormalize.pkl"]
    found = [c for c in candidates if c.is_file()]
    if len(found) != 1:
        raise FileNotFoundError(f"no single VecNormalize pickle for {str(p)!r} (looked for "
                                f"{[str(c) for c in candidates] or str(p / '*/vecnormalize.pkl')})")
    return found[0]


def convert(path: str | Path) -> Path:
    """Write the JSON statistics of the VecNormalize pickle of ``path`` (:func:`stats_pickle`) beside it;
    return the JSON's path. Unpickles the file: for trusted files only."""
    src = stats_pickle(path)
    with open(src, "rb") as fh:
        vec_normalize = pickle.load(fh)  # noqa: S301  (the point of this tool: a trusted file, once)
    name = "vecnormalize.json" if src.name == "vecnormalize.pkl" else src.with_suffix(".json").name
    return save_vecnormalize(vec_normalize, src.with_name(name))


def main(argv: list[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(prog="python -m agents.convert_model", description=__doc__.split("\n\n")[0],
                                     epilog="This unpickles each file, which runs any code it holds: convert only "
                                            "files you trust.")
    parser.add_argument("paths", nargs="+", help="model stems or zips, rl-zoo3 log folders, or .pkl files")
    args = parser.parse_args(argv)
    written = []
    for p in args.paths:
        try:
            out = convert(p)
        except (OSError, pickle.UnpicklingError, AttributeError, ValueError) as exc:
            raise SystemExit(f"convert_model: error: {p}: {exc}") from None
        print(f"{stats_pickle(p)} -> {out}")
        written.append(out)
    return written


if __name__ == "__main__":
    main(sys.argv[1:])
