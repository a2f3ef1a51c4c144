"""Run a notebook top to bottom and store its outputs in it (text and figures), without a
Jupyter installation:

    python notebooks/execute.py notebooks/rheometry.ipynb [more.ipynb ...]

Code cells run in order in one namespace; what a cell prints becomes a stream output and
every matplotlib figure it shows becomes a PNG display output. A failing cell stops the run
with its traceback and leaves the notebook file unchanged.
"""

import base64
import contextlib
import io
import json
import sys
import time
from pathlib import Path


def execute(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nb = json.loads(path.read_text())
    namespace = {"__name__": "__notebook__"}
    shown = []

    def show(*args, **kwargs):
        for num in plt.get_fignums():
            buf = io.BytesIO()
            plt.figure(num).savefig(buf, format="png", dpi=80, bbox_inches="tight")
            shown.append(base64.b64encode(buf.getvalue()).decode())
        plt.close("all")

    plt.show = show
    count = 0
    t0 = time.perf_counter()
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        count += 1
        out, shown[:] = io.StringIO(), []
        with contextlib.redirect_stdout(out):
            exec(compile("".join(cell["source"]), f"{path.name}[cell {i}]", "exec"), namespace)
        show()
        outputs = []
        if out.getvalue():
            outputs.append({"output_type": "stream", "name": "stdout",
                            "text": out.getvalue().splitlines(keepends=True)})
        outputs += [{"output_type": "display_data", "metadata": {},
                     "data": {"image/png": png, "text/plain": ["<Figure>"]}} for png in shown]
        cell["outputs"], cell["execution_count"] = outputs, count
        print(f"{path.name}: cell {i} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    path.write_text(json.dumps(nb, indent=1) + "\n")


if __name__ == "__main__":
    for p in sys.argv[1:]:
        execute(Path(p))
