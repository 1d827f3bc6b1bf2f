# Oscillating 2D drop: a lattice disc of R = 7.5 mm (l0 = 1 mm) stretched to a 5 % mode-2 ellipse;
# semi_major's period against Rayleigh omega^2 = 6 sigma/(rho R^3) (docs/two_phase.md)
scene: oscillating_drop2d
scheme: MPS-HS-HL-ECS-GC-BK
precision: float64
effects: [viscosity, surface_tension]
# kernel_gradient normals (not the schema's colour_fit, whose normals read the mode-2 lattice strain
# as curvature: period -10 %) and the smooth Dirichlet band (the hard switch: +11.8 %): measured
# period -0.1 % at l0 = 1 mm (docs/two_phase.md, "Capillary drops against theory")
surface_tension:
  curvature: kernel_gradient
pressure:
  surface_width: 0.1
fluid:
  density: 1000.0
  viscosity: 1.0e-4                   # 100 x water: viscous decay rate 4 nu/R^2 = 7 /s
  surface_tension: 0.0728
particles:
  spacing: 1.0e-3
time:
  t_end: 0.45                         # ~2.3 periods (T = 0.196 s)
  dt_max: 4.0e-4                      # capillary limit sqrt(rho l0^3/(2 pi sigma)) = 1.5e-3 s
geometry:
  radius: 0.008
  amplitude: 0.05
