# Elliptical drop (Monaghan 1994): R = 1 m, A = 100/s, exact semi-major axis 1.9445 m at 0.0076 s
scene: elliptical_drop2d
scheme: MPS-HS-HL-ECS-GC-BK-AC        # Case 4
particles:
  spacing: 0.025                      # ~5000 particles
time:
  t_end: 0.0076
geometry:
  radius: 1.0
  strain_rate: 100.0
