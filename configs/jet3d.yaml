# The paper's liquid jet (sec. 4.3): a 0.5 x 0.5 mm square water jet at 20 m/s (l0 = 0.05 mm)
# from a nozzle (inflow into preallocated slots) into still air on a jax-cfd staggered grid
# (every side an open pressure outflow: docs/two_phase.md). Outputs every 1e-6 s (1.5e-5, 3.2e-5 s of
# Fig. 15 among them). The 50 kPa reference pressure only offsets the incompressible gas pressure.
scene: jet3d
scheme: MPS-HS-HL-ECS-GC-BK-AC
effects: [viscosity, surface_tension, walls, gas, inflow]
particles:
  spacing: 5.0e-5
fluid:
  density: 1000.0
  viscosity: 1.0e-6
  surface_tension: 0.0728
gravity: [0.0, 0.0, 0.0]
time:
  t_end: 5.0e-5
  dt_max: 5.0e-7
  chunk: 2
output:
  interval: 1.0e-6
geometry:
  width: 5.0e-4
  velocity: 20.0
  channel_length: 2.0e-4
  box_length: 3.0e-3
  box_height: 2.0e-3
gas:                         # the Euler-grid air (docs/two_phase.md)
  density: 1.2
  viscosity: 1.5e-5
  cells_per_mm: 16
  boundaries: [outflow, outflow, outflow]   # open pressure outflow on every side (no sponge)
  reference_pressure: 5.0e4     # the paper's 50 kPa (an offset of the written pressure only)
