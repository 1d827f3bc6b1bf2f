# Hydrostatic square tank, H = 0.2 m, l0 = 10 mm
scene: hydrostatic3d
scheme: MPS-HS-HL-ECS-GC-BK-AC
particles:
  spacing: 0.01
gravity: [0.0, -9.8, 0.0]
time:
  t_end: 0.5
geometry:
  width: 0.1
  depth: 0.2
