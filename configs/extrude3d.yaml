# Extruding cube (paper sec. 4.2.2): the z > 0 half moves at 0.1 m/s along -z, Case 4
scene: extrude3d
scheme: MPS-HS-HL-ECS-GC-BK-AC
particles:
  spacing: 0.05
time:
  t_end: 1.0
  dt_max: 0.005
geometry:
  length: 1.0
  velocity: 0.1
