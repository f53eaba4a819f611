"""``python -m voila.pretrained MODEL_DIR --reproduce CMD ...``: ship a trained model (see :func:`voila.pretrained.ship`)."""

import argparse
import json

from voila.pretrained import ROOT, ship


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m voila.pretrained", description=ship.__doc__)
    parser.add_argument("model_dir", help="a finished `voila train` model directory")
    parser.add_argument("--reproduce", action="append", required=True,
                        help="a command that made the model, in order (repeat: collect, then train)")
    parser.add_argument("--dataset-dir", default=None, help="the dataset path written into model.json")
    parser.add_argument("--root", default=str(ROOT), help="where the problem's directory is written")
    args = parser.parse_args(argv)
    target = ship(args.model_dir, args.reproduce, root=args.root, dataset_dir=args.dataset_dir)
    manifest = json.loads((target / "MANIFEST.json").read_text())
    print(f"shipped {args.model_dir} -> {target} (fingerprint {manifest['fingerprint'][:16]})")


if __name__ == "__main__":
    main()
