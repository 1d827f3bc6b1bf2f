# 3D dam break: 0.2 x 0.4 x 0.1 m column in a 0.8 m long, 0.1 m deep tank
scene: dambreak3d
scheme: MPS-HS-HL-ECS-GC-BK-AC
effects: [gravity, viscosity, walls]
particles:
  spacing: 0.02
fluid:
  viscosity: 1.0e-6
gravity: [0.0, -9.8, 0.0]
time:
  t_end: 0.5
