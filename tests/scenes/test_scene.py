import numpy as np

from scenes.scene import Camera, Light, Material, Scene, Shape


def test_scene_json_round_trip_is_exact():
    mat = Material("black_poly_mailer", (0.02, 0.02, 0.025), 0.03, roughness=0.4)
    shape = Shape("box", np.eye(4), (0.3, 0.2, 0.1), mat, instance_id=1, semantic=3)
    cam = Camera("rgb", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), np.eye(4), 640, 480)
    light = Light("constant", np.eye(4), (0.5, 0.5, 0.5))
    scene = Scene("t", 7, [shape], [light], [cam], rig={"tof": np.eye(4)})
    js = scene.to_json()
    back = Scene.from_json(js)
    assert back.to_json() == js
    assert back.shapes[0].material == mat
