# Resting 3D drop: a 9 x 9 x 9 cube of water (l0 = 1 mm) relaxes to a sphere of R = 5.59 mm;
# p_centre against Young-Laplace 2 sigma/R, u_spurious = max|u| / sqrt(sigma/(rho R)) (docs/two_phase.md)
scene: drop_relax3d
scheme: MPS-HS-HL-ECS-GC-BK
precision: float64
effects: [viscosity, surface_tension]
fluid:
  density: 1000.0
  viscosity: 5.0e-4                   # 500 x water: damps the relaxation within ~0.1 s
  surface_tension: 0.0728
particles:
  spacing: 1.0e-3
time:
  t_end: 0.2
  dt_max: 2.0e-4                      # capillary limit sqrt(rho l0^3/(2 pi sigma)) = 1.5e-3 s
geometry:
  length: 0.008
