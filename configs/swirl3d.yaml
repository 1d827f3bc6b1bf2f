scene: swirl3d
