# Swirling cube (paper sec. 4.2.1): L = 1 m, omega = 10/s about z, l0 = 50 mm (9261 particles)
scene: swirl3d
scheme: MPS-HS-HL-ECS-GC-BK-AC        # Case 4 of Table 1
particles:
  spacing: 0.05
time:
  t_end: 0.5
geometry:
  length: 1.0
  omega: 10.0
