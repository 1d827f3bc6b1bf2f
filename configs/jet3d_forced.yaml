# A forced 3D jet that breaks up (issue 16 part 3; docs/two_phase.md "The forced jet"): a
# 0.5 x 0.5 mm square jet (area-equivalent radius a = w/sqrt(pi) = 0.282 mm, l0 = w/8) of water
# made 10x more viscous (nu = 1e-5: Ohnesorge 0.07; with 1e-6 the a/4.5 surface sheds spray) at
# U = 1.5 m/s (Weber rho U^2 a/sigma = 8.7) into still air, its exit velocity modulated
# u(t) = U (1 + eps0 sin 2 pi f t), eps0 = 0.2, f = 592.4 Hz: k a = 2 pi f a/U = 0.70, the fastest
# Rayleigh mode (omega = 618/s inviscid, 533/s with Weber's viscous term), linear estimate
# L_b = (U/omega) ln(4 omega/(k eps0 U)) = 2.96 mm (references.forced_jet_breakup_length).
# The free surface by neighbour asymmetry: with the number-density test the stretched core's
# interior particles fall below 0.97 n0, become surface particles and the jet (even the 2D sheet,
# which is not Rayleigh-unstable) falls apart at the particle scale (docs).  ~300 steps.
scene: jet3d
scheme: MPS-HS-HL-ECS-GC-BK-AC
effects: [viscosity, surface_tension, walls, gas, inflow]
particles:
  spacing: 6.25e-5
fluid:
  density: 1000.0
  viscosity: 1.0e-5
  surface_tension: 0.0728
gravity: [0.0, 0.0, 0.0]
pressure:
  surface_detection: asymmetry   # surface: neighbour asymmetry > 0.2 or n* < 0.8 n0 (mpsjax/surface.py)
time:
  t_end: 3.5e-3
  courant: 0.25
  dt_max: 2.0e-5
  chunk: 20
output:
  interval: 5.0e-4
geometry:
  width: 5.0e-4
  velocity: 1.5
  channel_length: 2.0e-4
  box_length: 6.0e-3
  box_height: 3.0e-3
inflow:
  perturbation:
    amplitude: 0.2
    frequency: 592.4
gas:
  density: 1.2
  viscosity: 1.5e-5
  cells_per_mm: 8
  boundaries: [outflow, outflow, outflow]
