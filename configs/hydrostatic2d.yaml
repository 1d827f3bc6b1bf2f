# Hydrostatic tank (paper sec. 4.1.3): H = 0.2 m, l0 = 5 mm; exact bottom pressure rho g H = 1960 Pa
scene: hydrostatic2d
scheme: MPS-HS-HL-ECS-GC-BK-AC
particles:
  spacing: 0.005
gravity: [0.0, -9.8]
time:
  t_end: 1.0
  dt_max: 0.001
pressure:
  surface_detection: asymmetry        # the smooth, robust free surface (docs/method_notes.md):
  surface_width: 0.25                 #   asymmetry detection, smooth Dirichlet band,
  density_relaxation: 0.01            #   mixed source,
  switch_width: 0.2                   #   GC / ECS switches blended
anticlustering:
  switch_width: 0.1                   # eq. 18's switch blended
geometry:
  width: 0.2
  depth: 0.2
