"""Run every documented block (the README, examples/README.md, docs/*.md) as written, each
from a fresh folder holding the example data, one after the other, and record what each took:
benchmarks/results/readme.json, shown on the docs' performance page. The main job's
``h_min.png`` becomes the README's figure (docs/images/h_min.png).

    python benchmarks/readme.py [--only README.md]
"""

import argparse
import json
import platform
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from helpers import documented_blocks, fresh_folder, run_block  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*", help="files (relative to the root) to run")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "readme.json"))
    args = p.parse_args()
    rows = []
    for where, line, lang, text in documented_blocks(ROOT):
        if args.only and where not in args.only:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            cwd = fresh_folder(Path(tmp) / "repo", ROOT)
            for r in run_block(lang, text, cwd):
                rows.append({"file": where, "line": line, "lang": lang,
                             "command": r["command"] if lang == "bash" else "the block",
                             "returncode": r["returncode"], "wall_s": r["wall_s"]})
                print(f"{where}:{line} {r['command'][:70]}: exit {r['returncode']}, "
                      f"{r['wall_s']:.1f} s", flush=True)
                if r["returncode"] != 0:
                    print(r["output"], flush=True)
            png = cwd / "results" / "collapse" / "h_min.png"
            if where == "README.md" and png.exists():
                shutil.copy(png, ROOT / "docs" / "images" / "h_min.png")
    Path(args.out).write_text(json.dumps({"machine": platform.platform(),
                                          "python": platform.python_version(),
                                          "blocks": rows}, indent=1) + "\n")
    print(args.out)
    return 0 if all(r["returncode"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
