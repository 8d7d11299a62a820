"""The world: its model, the world file, images and depth in and out, the writer lock, recovery files (pure Python)."""
