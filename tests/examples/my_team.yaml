# A user's own team: three arms (fully actuated, AP, PA) that form a right triangle.
name: my_team
method: distance
manipulators:
  - {kind: fa, base: [3.0, 0.0], q0: [pi/3, -pi/3]}
  - {kind: ap, base: [3.0, 2.0], q0: [pi/3, -pi/3]}
  - {kind: pa, base: [0.0, 2.0], q0: [-pi/6, -pi/3]}
graph:
  edges: [[1, 2], [2, 3], [3, 1]]    # 1-based, like the paper
shape:
  x_star: [[2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
gains: {k_s: 0.5, k_d: 0.4}
duration: 100.0
