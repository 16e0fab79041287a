"""On a GPU machine: the box known answers on CUDA against MuJoCo C, then a part's full run.

    python scripts/gpu_check.py OUT_DIR

Prints one line per check and writes gpu_check.json into OUT_DIR.
"""

import json
import os
import sys
import time

import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, ".."))
sys.path.insert(0, os.path.join(here, "..", "tests"))

from test_physics import OFFSET, box_part, known_grasps  # noqa: E402

from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    doc = {}
    for backend in ("cuda", "mujoco"):
        cfg = Config(sim=SimParams(backend=backend, lift_s=2.0))
        t0 = time.perf_counter()
        v = validate_grasps(box_part(), OFFSET, known_grasps(), cfg)
        r = v.result
        doc[backend] = {"device": v.device, "wall_s": time.perf_counter() - t0,
                        "code": r.code.tolist(), "rise_mm": (1e3 * r.rise_m).tolist(),
                        "max_tilt_deg": np.degrees(r.max_tilt_rad).tolist(),
                        "max_slip_mm": (1e3 * r.max_slip_m).tolist(),
                        "pen_wire_mm": None if r.pen_wire_m is None else
                        (1e3 * r.pen_wire_m).tolist(), "notes": v.notes}
        print(backend, doc[backend], flush=True)
    ok = doc["cuda"]["code"] == doc["mujoco"]["code"] and doc["cuda"]["code"][0] == 0
    doc["agree"] = ok
    print("box known answers on CUDA agree with MuJoCo C:", ok, flush=True)
    with open(os.path.join(out, "gpu_check.json"), "w") as f:
        json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()
