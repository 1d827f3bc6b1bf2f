# Dam break: a 0.2 m x 0.4 m water column collapsing in a 0.8 m tank (surge front in probes.csv)
scene: dambreak2d
scheme: MPS-HS-HL-ECS-GC-BK-AC
effects: [gravity, viscosity, walls]
particles:
  spacing: 0.01
fluid:
  density: 1000.0
  viscosity: 1.0e-6
gravity: [0.0, -9.8]
time:
  t_end: 0.5
geometry:
  column_width: 0.2
  column_height: 0.4
  tank_length: 0.8
  tank_height: 0.6
