import os

# Keep torch-free, display-free and reproducible; highway-env imports pygame for rendering.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
