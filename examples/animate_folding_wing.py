"""Record a run, then see it: the self-contained HTML animation, the PNG plots, and the meshcat view.

The folding wing of the main job with a frame recorder attached to the simulator. Writes
``out/animate_folding_wing/`` (or ``$PINFLEX_OUT``): ``folding_wing.html`` (open it in a browser; it
plays offline), ``plots/*.png`` and ``frames.npz`` (``pinflex view out/animate_folding_wing`` replays it
in meshcat on 127.0.0.1). Run: python examples/animate_folding_wing.py  (PINFLEX_T_END=0.2 for a short run)
"""

import os
from pathlib import Path

from pinflex import assembly, io, sim, viz

root = Path(__file__).resolve().parents[1]
out = Path(os.environ.get("PINFLEX_OUT", root / "out" / "animate_folding_wing"))
system = assembly.build_system(io.load_model(root / "models" / "folding_wing.urdf"))

recorder = viz.FrameRecorder(system, every=2)  # every other step: 101 frames for the 1 s run
result = sim.simulate(
    system, sim.SimulationOptions(t_end=float(os.environ.get("PINFLEX_T_END", "1.0"))), observer=recorder
)
frames = recorder.frames()

out.mkdir(parents=True, exist_ok=True)
frames.save(out / "frames.npz")
html = viz.export_html(frames, out / "folding_wing.html", title="folding wing")
plots = viz.write_plots(result, system, out / "plots")
print(f"{frames.n_frames} frames of {result.summary['steps']} steps; {result.summary['stopped_because']}")
print(f"animation {html} ({html.stat().st_size / 1e6:.1f} MB); plots: {', '.join(p.name for p in plots)}")
print(f"replay in meshcat: pinflex view {out}")
