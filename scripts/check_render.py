"""Exit 0 when SAPIEN can render one frame on this machine, 1 otherwise (used by setup.sh)."""

import sys

import sapien

try:
    scene = sapien.Scene()
    scene.set_ambient_light([0.5, 0.5, 0.5])
    camera = scene.add_camera("probe", 16, 16, 1.0, 0.01, 10.0)
    scene.update_render()
    camera.take_picture()
    camera.get_picture("Color")
except Exception as err:  # any failure means "no usable device"
    print(f"render check failed: {err}", file=sys.stderr)
    sys.exit(1)
print("render ok")
