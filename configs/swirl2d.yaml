# Swirling square patch of water (paper sec. 4.1): L = 1 m, omega = 10/s, l0 = 25 mm (1681 particles)
scene: swirl2d
scheme: MPS-HS-HL-ECS-GC-OK-AC        # Case 5 of Table 1
precision: float64
particles:
  spacing: 0.025
time:
  t_end: 0.5
  courant: 0.2
anticlustering:
  alpha: 3.0
  beta: 2.0
  sound_speed: 70.7                   # 10 x the corner speed omega L / sqrt(2)
pressure:                             # tolerance: the precision's default (1e-8; float32 1e-5)
  surface_threshold: 0.93             # 0.97 sheds surface rows with the OK kernel (docs/method_notes.md)
geometry:
  length: 1.0
  omega: 10.0
