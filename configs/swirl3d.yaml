# Swirling cube (paper sec. 4.2.1): L = 1 m, omega = 10/s about z, l0 = 50 mm (9261 particles)
scene: swirl3d
scheme: MPS-HS-HL-ECS-GC-BK-AC        # Case 4 of Table 1
effects: [collision]                  # + the collision model: float32 completes (docs/method_notes.md);
                                      # --set effects=[] for the paper's Case 4 alone
particles:
  spacing: 0.05
time:
  t_end: 0.5
geometry:
  length: 1.0
  omega: 10.0
