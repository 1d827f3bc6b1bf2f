# Elliptical drop (Monaghan 1994): R = 1 m, A = 100/s, exact semi-major axis 1.9445 m at 0.0076 s
scene: elliptical_drop2d
scheme: MPS-HS-HL-ECS-GC-BK-AC        # Case 4
effects: [shifting]                   # keeps the lattice from turning into columns (docs/method_notes.md)
particles:
  spacing: 0.025                      # ~5000 particles
time:
  t_end: 0.0076
  courant: 0.3                        # 130 steps: semi-major +0.67% (0.2: 190 steps, -0.52%)
pressure:
  surface_detection: asymmetry        # the smooth, robust free surface (docs/method_notes.md):
  surface_width: 0.25                 #   asymmetry detection, smooth Dirichlet band,
  density_relaxation: 0.01            #   mixed source,
  switch_width: 0.2                   #   GC / ECS switches blended
  tolerance: 1.0e-6                   # the semi-axis is the same to 4 digits as with 1e-8
  preconditioner: two_level           # 2D at 5000 particles: 39 instead of 117 CG it/step, 0.6x the
                                      #   solve time of Jacobi (docs/benchmarks.md)
anticlustering:
  switch_width: 0.1                   # eq. 18's switch blended
shifting:
  coefficient: 3.0                    # 2: semi-major -1.3 %; 4: semi-minor +0.9 %; 6 unstable
geometry:
  radius: 1.0
  strain_rate: 100.0
