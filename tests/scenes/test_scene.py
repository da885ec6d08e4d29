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


def test_nir_roughness_is_serialized_only_when_set():
    plain = Material("brown_cardboard", (0.4, 0.25, 0.1), 0.6, roughness=0.8)
    assert "nir_roughness" not in plain.to_dict() and plain.sensor_roughness == 0.8
    film = Material("black_poly_mailer", (0.02, 0.02, 0.02), 0.03, roughness=0.3, nir_roughness=0.9)
    assert film.to_dict()["nir_roughness"] == 0.9 and film.sensor_roughness == 0.9
    assert Material.from_dict(film.to_dict()) == film
    assert Material.from_dict(plain.to_dict()) == plain


def test_material_dict_holds_every_field_as_dataclasses_would():
    """Material.to_dict is written out for speed: every dataclass field (a new one too) must appear, with
    asdict's values (albedo as a list, nir_roughness only when set), and the texture must be a copy."""
    import dataclasses

    tex = {"kind": "checker", "scale": 0.05, "albedo2": [0.1, 0.2, 0.3]}
    for m in (Material("a", (0.2, 0.3, 0.4), 0.5, 0.3, 1.0, tex, 0.9), Material("b", (0.5, 0.5, 0.5), 0.6)):
        ref = dataclasses.asdict(m)
        ref["albedo"] = list(m.albedo)
        if m.nir_roughness is None:
            del ref["nir_roughness"]
        d = m.to_dict()
        assert d == ref and list(d) == list(ref)
        if m.texture is not None:
            d["texture"]["albedo2"][0] = 9.0
            assert m.texture["albedo2"][0] == 0.1


def test_nir_roughness_takes_no_random_draw_and_maps_the_visible_quantile():
    import dataclasses

    from scenes import materials as M

    spec = M.MATERIALS["black_poly_mailer"]
    assert spec.nir_roughness is not None
    token = M.OVERLAY.set({"black_poly_mailer": dataclasses.replace(spec, nir_roughness=None)})
    try:
        rng_a = np.random.default_rng(5)
        without = M.sample_material("black_poly_mailer", rng_a)
    finally:
        M.OVERLAY.reset(token)
    rng_b = np.random.default_rng(5)
    with_nir = M.sample_material("black_poly_mailer", rng_b)
    # the same stream: every other field equal and the generators in the same state
    assert dataclasses.replace(with_nir, nir_roughness=None) == without
    assert rng_a.random() == rng_b.random()
    lo, hi = spec.roughness
    q = (with_nir.roughness - lo) / (hi - lo)
    n_lo, n_hi = spec.nir_roughness
    assert abs(with_nir.nir_roughness - (n_lo + q * (n_hi - n_lo))) < 1e-6
    # a scene serialized before the key existed gets the same value back
    assert M.with_nir_roughness(without) == with_nir
    # entries without an NIR value are untouched
    card = M.sample_material("brown_cardboard", np.random.default_rng(1))
    assert card.nir_roughness is None and M.with_nir_roughness(card) is card
