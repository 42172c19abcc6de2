"""The Lyapunov monitor's verdicts at the default settings (the table of docs/simulate.md).

The correct law in every paper case (100 s), friction, three deliberately wrong controllers (the
test controllers of tests/broken_controllers.py: 1 % short spring compensation on arm 3, the sign of k_D
on one joint of arm 1, the sign of one edge's term in controller 2), the disturbances under which
the monitor reports, and the 30 % stiffness mismatch that diverges.

Run:  .venv/bin/python benchmarks/monitor_verdicts.py
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from broken_controllers import factory  # noqa: E402  (the deliberately wrong controllers)

from flexform_drake.scenario.disturbances import Disturbances  # noqa: E402
from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402


def _ratio(result) -> str:
    match = re.search(r"= ([0-9.e+-]+) of its scale", result.monitor.message)
    return match.group(1) if match else "-"


def _verdict(result) -> str:
    v = result.monitor
    if v.status == "ok":
        return (f"ok, identity {_ratio(result)} of the scale, rise {result.max_U_rise:.1e} J, "
                f"balance {result.energy_drift:.1e} J")
    return f"{v.status}, {v.check}, {v.max_violation:.3g} at t = {v.time:.3f} s"


def main() -> None:
    for case in (1, 2, 3, 4):
        for method in ("distance", "displacement"):
            print(f"case{case} {method} 100 s: {_verdict(simulate(paper_case(case, method=method), duration=100))}")
    friction = Disturbances(viscous_friction=0.05, coulomb_friction=0.02)
    print(f"case2 friction B=0.05 F=0.02: {_verdict(simulate(paper_case(2, disturbances=friction)))}")
    for variant, only in (("spring_short_1pct", 2), ("flipped_kd_joint", 0), ("flipped_edge", 1)):
        result = simulate(paper_case(2), controller_factory=factory(variant, only))
        print(f"case2 {variant} (controller {only + 1}): {_verdict(result)}")
    for name, d, kwargs in (("stiffness mismatch 0.01", Disturbances(stiffness_mismatch=0.01), {}),
                            ("camera noise 0.02, accuracy 1e-4", Disturbances(camera_noise=0.02), {"accuracy": 1e-4}),
                            ("torque limit 0.5", Disturbances(torque_limit=0.5), {}),
                            ("camera 50 Hz, delay 0.04 s", Disturbances(camera_rate=50, camera_delay=0.04), {})):
        print(f"case2 {name}, 5 s: {_verdict(simulate(paper_case(2, disturbances=d), duration=5, **kwargs))}")
    start = time.perf_counter()
    result = simulate(paper_case(2, disturbances=Disturbances(stiffness_mismatch=0.3)), duration=30)
    print(f"case2 stiffness mismatch 0.3, 30 s: {result.monitor} ({time.perf_counter() - start:.2f} s)")


if __name__ == "__main__":
    main()
