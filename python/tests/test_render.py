"""render(): the CLI's bits, from a dict or a file; progress, the GIL, errors."""

import json
import threading
import time

import h5py
import numpy as np
import pytest

import nlos
from conftest import ROOT, write_json


def test_render_through_python_equals_the_cli_to_the_bit(tiny_scene, tmp_path, cli):
    scene = write_json(tmp_path / "tiny.json", tiny_scene)
    cli("render", scene, "-o", tmp_path / "cli.h5")
    r = nlos.render(tiny_scene)
    for tag, ours in [("", r.expected), (".counts", r.counts), (".direct", r.direct),
                      (".direct_counts", r.direct_counts)]:
        path = tmp_path / f"cli{tag}.h5"
        theirs = nlos.read_capture(path)
        assert ours is not None, tag
        # the samples, bit for bit, through our reader and through h5py's
        assert ours.transients.tobytes() == theirs.transients.tobytes(), tag
        with h5py.File(path, "r") as f:
            H = f["H"][()]
        assert H.dtype == np.float32 and H.shape == ours.H.shape
        assert H.tobytes() == np.ascontiguousarray(ours.H).tobytes(), tag
        # and every other field (scene_info: the scene text, on the main capture only)
        for k, v in theirs.to_dict().items():
            if k == "scene_info":
                continue
            w = ours.to_dict()[k]
            assert (np.array_equal(v, w) if isinstance(v, np.ndarray) else v == w), (tag, k)
    assert r.expected.scene_info == json.dumps(tiny_scene)
    assert r.stats["paths"] > 0 and r.stats["energy_binned"] > 0


def test_a_scene_file_renders_as_its_dict(tiny_scene, tmp_path):
    scene = write_json(tmp_path / "tiny.json", tiny_scene)
    a, b = nlos.render(scene), nlos.render(tiny_scene)
    assert a.expected.transients.tobytes() == b.expected.transients.tobytes()
    # the same bits at any thread count and a new seed changes only the noise
    c = nlos.render(tiny_scene, threads=1)
    assert c.counts.transients.tobytes() == b.counts.transients.tobytes()
    d = nlos.render(tiny_scene, seed=99)
    assert not np.array_equal(d.counts.transients, b.counts.transients)


def test_progress_reaches_a_callback_and_tqdm(tiny_scene):
    seen = []
    nlos.render(tiny_scene, progress=lambda done, total: seen.append((done, total)))
    assert seen and seen[-1] == (16, 16)
    assert all(b[0] >= a[0] for a, b in zip(seen, seen[1:]))
    tqdm = pytest.importorskip("tqdm")
    import io
    with tqdm.tqdm(file=io.StringIO()) as bar:
        nlos.render(tiny_scene, progress=nlos.tqdm_progress(bar))
        assert bar.n == bar.total == 16


def test_an_exception_in_the_callback_is_raised_after_the_work(tiny_scene):
    def boom(done, total):
        raise KeyboardInterrupt("stop")
    with pytest.raises(KeyboardInterrupt, match="stop"):
        nlos.render(tiny_scene, progress=boom)


def test_the_gil_is_released_while_rendering(tiny_scene):
    tiny_scene["capture"]["scan"]["n"] = [8, 8]
    tiny_scene["render"]["threads"] = 1
    ticks = 0
    th = threading.Thread(target=nlos.render, args=(tiny_scene,))
    t0 = time.perf_counter()
    th.start()
    while th.is_alive():
        ticks += 1
        time.sleep(0.002)
    th.join()
    took = time.perf_counter() - t0
    # With the GIL held for the whole call the main thread could not run until the render
    # returned (one or two ticks); released, it ticks all along.
    assert took > 0.05 and ticks >= 10, (ticks, took)


@pytest.mark.parametrize("name, needles", [
    ("missing_mesh.json", ["does-not-exist.obj"]),
    ("malformed.json", ["malformed.json:6:", "malformed JSON"]),
    ("unknown_field.json", ["albdeo", "hidden[0].material"]),
    ("nan_vertex.json", ["nan_vertex.obj", "finite"]),
    ("degenerate.json", ["degenerate"]),
    ("empty_pattern.json", ["capture.scan"]),
    ("huge_window.json", ["memory"]),
])
def test_bad_scenes_raise_scene_or_render_errors_naming_the_problem(name, needles):
    with pytest.raises((nlos.SceneError, nlos.RenderError)) as e:
        nlos.render(ROOT / "tests" / "bad" / name)
    for n in needles:
        assert n in str(e.value), str(e.value)


def test_a_typo_in_a_scene_dict_names_its_json_path(tiny_scene):
    with pytest.raises(TypeError):
        nlos.render(42)
    with pytest.raises(ValueError, match="sampling applies to the monte_carlo method"):
        nlos.render(tiny_scene, sampling="stratified")
    tiny_scene["hidden"][0]["material"]["albdeo"] = 1
    with pytest.raises(nlos.SceneError) as e:
        nlos.render(tiny_scene)
    assert "albdeo" in str(e.value) and "hidden[0].material" in str(e.value), str(e.value)
