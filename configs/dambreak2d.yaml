scene: dambreak2d
