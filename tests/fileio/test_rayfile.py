"""The .ray parser: grammar, semantics, and errors that name file, line and column."""

import math

import numpy as np
import pytest
from conftest import ROOT

import raytrace_jax as rt

HEAD = "SBT-raytracer 1.0\n"


def parse(text, **kw):
    return rt.parse_scene(HEAD + text, source="t.ray", width=kw.pop("width", 16), **kw)


def test_comments_colour_spellings_and_optional_semicolons():
    scene = parse("""
        // line comment
        /* block
           comment */
        camera { position = (1, 2, 3) viewdir = (0, 0, -1); updir = (0, 1, 0) }
        point_light { position = (0, 5, 0); colour = (1, .5, 0.25) }
        directional_light { direction = (0, -2, 0) color = (1e-1, 0.2, 0.3); }
        ambient_light { color = (0.1, 0.1, 0.1); } ambient_light { colour = (0.2, 0, 0) }
        ;
        sphere { material = { diffuse = (0.5, 0.5, 0.5) } }
    """)
    np.testing.assert_allclose(scene.camera.position, [1, 2, 3])
    np.testing.assert_allclose(scene.lights[0].color, [1, 0.5, 0.25])
    np.testing.assert_allclose(scene.lights[1].color, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(scene.ambient, [0.3, 0.1, 0.1])  # ambient lights are summed
    assert float(scene.lights[0].quadratic) == 1.0 and float(scene.lights[0].constant) == 0.0


def test_transforms_compose_outermost_last():
    scene = parse(
        "translate(0, 0, -2, scale(15, 15, 1, rotate(0, 0, 1, 1.5707963267948966, box {})));"
    )
    m = np.asarray(scene.objects[0].transform)
    expected = (
        np.asarray(rt.translate(0, 0, -2))
        @ np.asarray(rt.scale(15, 15, 1))
        @ np.asarray(rt.rotate((0, 0, 1), math.pi / 2))
    )
    np.testing.assert_allclose(m, expected, atol=1e-6)


def test_transform_rows_and_uniform_scale():
    scene = parse("transform((1,0,0,4), (0,2,0,5), (0,0,3,6), (0,0,0,1), scale(2, sphere {}))")
    np.testing.assert_allclose(
        np.asarray(scene.objects[0].transform),
        [[2, 0, 0, 4], [0, 4, 0, 5], [0, 0, 6, 6], [0, 0, 0, 1]],
    )


def test_default_named_and_group_materials_inherit():
    scene = parse("""
        material = { diffuse = (0.1, 0.2, 0.3); name base; }
        sphere {}
        sphere { material = { specular = (1, 1, 1); } }
        { material = { emissive = (0, 1, 0); } box {} }
        square { material = base; }
        cylinder {}
    """)
    mats = [o.material for o in scene.objects]
    np.testing.assert_allclose(mats[0].diffuse, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(mats[1].diffuse, [0.1, 0.2, 0.3])  # a block copies the default
    np.testing.assert_allclose(mats[1].specular, 1.0)
    np.testing.assert_allclose(mats[2].emissive, [0, 1, 0])  # group-local material
    np.testing.assert_allclose(mats[3].diffuse, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(mats[4].emissive, 0.0)  # the group's material did not leak out
    assert float(mats[0].reflective[0]) == 0.0  # UT16+: k_r does not default to k_s


def test_kr_defaults_to_ks_switch_and_shininess_scale():
    compat = rt.Compat(kr_defaults_to_ks=True, shininess_scale=128.0)
    scene = parse(
        "sphere { material = { specular = (0.3, 0.4, 0.5); shininess = 0.5; } }", compat=compat
    )
    np.testing.assert_allclose(scene.objects[0].material.reflective, [0.3, 0.4, 0.5])
    assert float(scene.objects[0].material.shininess) == 64.0


def test_polymesh_fan_gennormals_and_cone_defaults():
    scene = parse("""
        polymesh { points = ((0,0,0), (1,0,0), (1,1,0), (0,1,0)); faces = ((0,1,2,3)); gennormals; }
        cone { capped = false; top_radius = 0; }
    """)
    mesh, cone = scene.objects
    np.testing.assert_array_equal(np.asarray(mesh.faces), [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(np.asarray(mesh.normals), np.tile([0, 0, 1.0], (4, 1)))
    assert not cone.capped and float(cone.top_radius) == pytest.approx(1e-4)
    assert float(cone.bottom_radius) == 1.0 and float(cone.height) == 1.0


def test_camera_aspect_fov_and_quaternion():
    scene = parse("camera { aspectratio = 2; fov = 30; quaternian = (0, 0, 0, 1); }", width=64)
    cam = scene.camera
    assert (cam.width, cam.height) == (64, 32)
    assert float(cam.fov) == 30
    np.testing.assert_allclose(cam.viewdir, [0, 0, -1])  # the identity rotation
    ut = parse("camera { viewdir = (-1, 0, -.3); updir = (0, 0, 1); }", compat="ut2026")
    assert ut.camera.basis == "as_written" and ut.camera.sampling == "corner"


def test_showcase_ray_matches_the_python_scene(x64):
    from showcase import showcase_scene

    loaded = rt.load_scene(ROOT / "examples/scenes/showcase.ray", width=48, height=48)
    a = np.asarray(rt.render(loaded, depth=3))
    b = np.asarray(rt.render(showcase_scene(48, 48), depth=3))
    np.testing.assert_allclose(a, b, atol=1e-9)


@pytest.mark.parametrize(
    "text, where, message",
    [
        ("sphere { materal = { } }", "2:10", "unknown keyword 'materal'"),
        ("skybox { position = (0,0,0) }", "2:1", "'skybox' is an extension"),
        ("sphere { material = { diffuse = (1, 2) } }", "2:38", "expected ','"),
        ("sphere { material = { index = -1 } }", "2:1", "Material.index"),
        ("scale(-1, 0, 1, sphere {})", "2:1", "singular"),
        ("translate(1, 2, 3, sphere {}", "2:29", "to close 'translate'"),
        ("sphere {", "2:9", "not closed"),
        ("polymesh { points = ((0,0,0)); faces = ((0, 1, 2)); }", "2:41", "bad face"),
        (
            "polymesh { points = ((0,0,0),(1,0,0),(0,1,0)); faces = ((0, 1)); }",
            "2:57",
            "at least 3",
        ),
        (
            "polymesh { points = ((0,0,0),(1,0,0),(0,1,0)) faces = ((0, 1, 2)); }",
            "2:47",
            "required",
        ),
        (
            'sphere { material = { diffuse = map("a.bmp"); } }',
            "2:33",
            "texture file a.bmp not found",
        ),
        ("sphere { material = nosuch; }", "2:21", "unknown material name"),
        ("point_light { colour = (1,1,1); }", "2:1", "needs a 'position'"),
        (
            "point_light { position = (0,0,0); position = (1,1,1); color = (1,1,1) }",
            "2:35",
            "given twice",
        ),
        ("sphere { material = { diffuse = (1e999, 0, 0) } }", "2:34", "out of range"),
        ("/* never closed", "2:1", "unterminated"),
        ("sphere { } / ", "2:12", "lone '/'"),
        ("camera { fov = 200; }", "2:1", "fov"),
        ("cone { bottom_radius = -0.5; }", "2:8", "cone bottom_radius must be finite and >= 0"),
        (
            "sphere { material = { glossiness = 0.2; } }",
            "2:23",
            "'glossiness' is an extension .*distribution ray tracing",
        ),
        ("cone { height = 0; }", "2:8", "cone height must be finite and > 0, got 0"),
    ],
)
def test_errors_name_file_line_and_column(text, where, message):
    with pytest.raises(rt.SceneError, match=message) as info:
        parse(text)
    assert str(info.value).startswith(f"t.ray:{where}:"), str(info.value)


def test_header_and_nesting_limits():
    with pytest.raises(rt.SceneError, match="t.ray:1:1: a .ray file starts"):
        rt.parse_scene("sphere {}", source="t.ray")
    deep = "translate(0,0,0, " * 5000 + "sphere {}" + ")" * 5000
    with pytest.raises(rt.SceneError, match="nested deeper"):
        parse(deep)


def test_load_scene_reports_binary_files(tmp_path):
    path = tmp_path / "bad.ray"
    path.write_bytes(b"SBT-raytracer 1.0\n\xff\xfe\x00")
    with pytest.raises(rt.SceneError, match="bad.ray:1:1: not a text file"):
        rt.load_scene(path)
