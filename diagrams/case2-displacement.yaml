# Paper Section 4, case2-displacement (generated from flexform_drake.scenario.paper.paper_case;
# regenerate with `python diagrams/regenerate.py`). Schema: docs/scenarios.md
name: case2-displacement
method: displacement
manipulators:
- kind: fa
  base: [0.0, 0.0]
  beta: 0.0
  q0: [-1.5707963267948966, 1.0471975511965976]
  v0: [0.0, 0.0]
- kind: fa
  base: [3.0, 0.0]
  beta: 0.0
  q0: [1.0471975511965976, -1.0471975511965976]
  v0: [0.0, 0.0]
- kind: ap
  base: [3.0, 2.0]
  beta: 0.0
  q0: [1.0471975511965976, -1.0471975511965976]
  v0: [0.0, 0.0]
- kind: pa
  base: [0.0, 2.0]
  beta: 0.0
  q0: [-0.5235987755982988, -1.0471975511965976]
  v0: [0.0, 0.0]
graph:
  edges:
  - [1, 2]
  - [2, 3]
  - [3, 4]
  - [4, 1]
  - [1, 3]
shape:
  x_star:
  - [0.0, 0.0]
  - [1.9996953903127825, 0.03490481287456702]
  - [1.9647905774382155, 2.0346002031873494]
  - [-0.03490481287456702, 1.9996953903127825]
gains: {k_s: 0.5, k_d: 0.4}
duration: 1000.0
