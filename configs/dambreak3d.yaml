scene: dambreak3d
