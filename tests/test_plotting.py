"""Figures and view.html: produced by the demo by default, not blank, layer colours = layers used, the view's
embedded positions equal trajectories.csv, and the page renders and plays in headless Chromium."""

import base64
import copy
import csv
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.image import imread
from scipy.spatial.distance import pdist

from formation4d import plotting
from formation4d.cli import main
from formation4d.errors import InputError
from formation4d.plotting import PlanData, layer_colours, layer_palette, load_plan_dir

CHROMIUM = shutil.which("chromium") or (Path("/usr/bin/chromium") if Path("/usr/bin/chromium").exists() else None)
FIGURES = ["stage_1.png", "stage_2.png", "mission.png", "top_view.png", "separation.png"]


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    """The demo written through the CLI with its default options (figures on)."""
    out = tmp_path_factory.mktemp("plot") / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def demo_data(demo_dir):
    return load_plan_dir(demo_dir)


def _read_csv_oracle(path):
    """trajectories.csv read with the csv module only (independent of formation4d.files)."""
    rows = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["uav"]), []).append([float(r[k]) for k in ("t_s", "x_m", "y_m", "z_m")])
    return {k: np.array(v) for k, v in rows.items()}


def _at(track, t):
    return np.array([np.interp(t, track[:, 0], track[:, c]) for c in (1, 2, 3)])


def _non_background(img):
    rgb = img[..., :3]
    return float(np.mean(np.any(np.abs(rgb - 1.0) > 0.02, axis=-1)))


def _route_colours(fig):
    """Distinct RGBA colours of every ``routes`` collection in a figure."""
    cols = set()
    found = 0
    for ax in fig.axes:
        for coll in ax.collections:
            if coll.get_gid() == "routes":
                found += 1
                cols.update(tuple(np.round(c, 6)) for c in coll.get_colors())
    assert found, "no routes collection in the figure"
    return cols


# ------------------------------------------------------------------------------------------ colours


def test_layer_colours_one_distinct_colour_per_layer_flown():
    cm = layer_colours([2, 1, 0, 0, 1, 0, 0, 2, 1, 0])
    assert sorted(cm) == [0, 1, 2]
    assert len(set(cm.values())) == 3
    # gaps: layers 0 and 3 only, palette fixed by the mission's highest number
    cm = layer_colours([0, 3, 3, 0], max_rising=5)
    assert sorted(cm) == [0, 3]
    pal = layer_palette(5)
    assert cm[0] == pal[0] and cm[3] == pal[3]
    for top in (0, 9, 10, 19, 20, 63):
        assert len(set(layer_palette(top))) == top + 1


def test_layer_colours_rejects_bad_numbers():
    with pytest.raises(InputError, match=r"^rising numbers must be >= 0, got -1$"):
        layer_colours([0, -1])
    with pytest.raises(InputError, match=r"^rising number 4 above the palette's highest 2$"):
        layer_colours([0, 4], max_rising=2)


# ------------------------------------------------------------------------------------------ the demo


def test_demo_writes_figures_and_view_by_default(demo_dir):
    for name in FIGURES:
        assert (demo_dir / "figures" / name).stat().st_size > 10_000, name
    html = (demo_dir / "view.html").read_text(encoding="utf-8")
    assert html.count('<script src="http') == 0
    assert "<script src=" not in html and "<link" not in html  # everything inlined
    assert "Plotly.newPlot" in html and len(html) > 1_000_000  # plotly.js itself is in the page


def test_no_figures_flag_and_plan_without_figures(tmp_path):
    assert main(["demo", "--out", str(tmp_path / "d"), "--no-figures"]) == 0
    assert not (tmp_path / "d" / "figures").exists() and not (tmp_path / "d" / "view.html").exists()


@pytest.mark.parametrize("name", FIGURES)
def test_figure_is_not_blank(demo_dir, name):
    img = imread(demo_dir / "figures" / name)
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 800
    frac = _non_background(img)
    assert 0.03 < frac < 0.9, f"{name}: {frac:.3f} of pixels differ from the white background"
    assert img[..., :3].std() > 0.08
    # the layer colours are actually painted (tab10 blue = layer 0, orange = layer 1, green = layer 2)
    if name != "separation.png":
        for c in layer_palette(2):
            close = np.all(np.abs(img[..., :3] - np.array(c[:3])) < 0.06, axis=-1)
            assert close.sum() > 30, f"{name}: colour {to_hex(c)} hardly present"


def test_stage_figures_colour_count_equals_layers_used(demo_data):
    for k, s in enumerate(demo_data.stages):
        fig = plotting.stage_figure(demo_data, k)
        cols = _route_colours(fig)
        assert len(cols) == s["layers_used"] == len(set(s["rising_numbers"]))
        # each UAV's route has the colour of its own rising number
        coll = next(c for c in fig.axes[0].collections if c.get_gid() == "routes")
        pal = layer_palette(demo_data.max_rising)
        for i, r in enumerate(s["rising_numbers"]):
            assert tuple(coll.get_colors()[i]) == pytest.approx(pal[r])
        legend_layers = [t.get_text() for t in fig.legends[0].get_texts() if t.get_text().startswith("layer")]
        assert len(legend_layers) == s["layers_used"]
        # UAV numbers at start and at slot for a small fleet
        assert len(fig.axes[0].texts) == 2 * demo_data.n_uavs


def test_colour_count_follows_rising_numbers_with_gaps(demo_data):
    doc = copy.deepcopy(demo_data.plan)
    doc["stages"][0]["rising_numbers"] = [0, 5, 5, 0, 0, 0, 5, 0, 0, 0]  # two layers, 0 and 5
    doc["stages"][1]["rising_numbers"] = list(range(10))  # ten layers
    data = PlanData(demo_data.waypoints, doc)
    assert len(_route_colours(plotting.stage_figure(data, 0))) == 2
    assert len(_route_colours(plotting.stage_figure(data, 1))) == 10
    assert len(_route_colours(plotting.top_view_figure(data))) == 10  # union over panels {0..9}
    assert len(_route_colours(plotting.mission_figure(data))) == 10


# ------------------------------------------------------------------------------------------ separation


def test_min_distance_curve_matches_all_pairs_oracle(demo_dir, demo_data):
    t = np.linspace(0, demo_data.duration_s, 97)
    curve = plotting.min_distance_curve(demo_data.waypoints, t)
    tracks = _read_csv_oracle(demo_dir / "trajectories.csv")
    for j, tj in enumerate(t):
        pts = np.array([_at(tracks[k], tj) for k in sorted(tracks)])
        assert curve[j] == pytest.approx(pdist(pts).min(), abs=1e-9)


def test_separation_grid_holds_the_exact_minimum(demo_data):
    v = demo_data.plan["verification"]
    t = plotting.separation_times(demo_data)
    assert len(t) >= plotting.SEPARATION_MIN_SAMPLES and v["t_s"] in t
    for s in demo_data.stages:
        assert s["start_time_s"] in t and s["end_time_s"] in t
    curve = plotting.min_distance_curve(demo_data.waypoints, t)
    # the verifier's exact minimum is on the curve, and nothing on the dense grid is below it
    assert curve[np.searchsorted(t, v["t_s"])] == pytest.approx(v["min_separation_m"], abs=1e-6)
    assert curve.min() >= v["min_separation_m"] - 1e-6
    assert curve.min() == pytest.approx(v["min_separation_m"], abs=1e-6)
    fig = plotting.separation_figure(demo_data, t, curve)
    ax = fig.axes[0]
    mark = next(line for line in ax.lines if line.get_gid() == "exact-minimum")
    assert mark.get_xdata()[0] == v["t_s"] and mark.get_ydata()[0] == v["min_separation_m"]
    assert any(line.get_ydata()[0] == demo_data.safe_distance_m for line in ax.lines if line.get_gid() is None)


# ------------------------------------------------------------------------------------------ thinning


def _synthetic(n, duration_s=40.0):
    rng = np.random.default_rng(7)
    a = rng.uniform(-100, 100, (n, 3))
    b = rng.uniform(-100, 100, (n, 3))
    wps = [(np.array([0.0, duration_s]), np.stack([a[i], b[i]])) for i in range(n)]
    doc = {
        "scenario": {
            "name": "synthetic",
            "n_uavs": n,
            "safe_distance_m": 0.1,
            "layer_spacing_m": 2.0,
            "formations": [{"name": "a", "slots": a.tolist()}, {"name": "b", "slots": b.tolist()}],
        },
        "stages": [
            {
                "index": 1,
                "from": "a",
                "to": "b",
                "start_time_s": 0.0,
                "end_time_s": duration_s,
                "strategy": "straight",
                "rising_numbers": (np.arange(n) % 4).tolist(),
                "layers_used": 4,
            }
        ],
        "verification": {},
    }
    return PlanData(wps, doc)


def test_big_fleets_are_thinned():
    big = _synthetic(1000)
    assert len(plotting.view_times(big)) == plotting.VIEW_POINT_BUDGET // 1000 == 200
    assert len(plotting.view_times(_synthetic(10))) == plotting.VIEW_MAX_FRAMES
    assert len(plotting.view_times(_synthetic(20000))) == plotting.VIEW_MIN_FRAMES
    n_sep = len(np.linspace(0, 1, int(np.clip(plotting.SEPARATION_BUDGET // 1000, 500, 4000))))
    assert n_sep <= len(plotting.separation_times(big)) <= n_sep + 10
    fig = plotting.stage_figure(big, 0)
    assert len(fig.axes[0].texts) == 0  # no UAV numbers above LABEL_LIMIT
    assert len(_route_colours(fig)) == 4
    small = _synthetic(plotting.LABEL_LIMIT)
    assert len(plotting.stage_figure(small, 0).axes[0].texts) == 2 * plotting.LABEL_LIMIT


# ------------------------------------------------------------------------------------------ view.html


def _decode(v):
    if isinstance(v, dict) and "bdata" in v:
        a = np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"]).newbyteorder("<"))
        return a.reshape(v["shape"]) if "shape" in v else a
    return np.asarray(v)


def _embedded(html):
    """(data, layout, frames) parsed back from the page's Plotly.newPlot / Plotly.addFrames calls."""
    dec = json.JSONDecoder()
    i = html.index("Plotly.newPlot(")
    i = html.index('"formation4d-view"', i) + len('"formation4d-view"')
    i = html.index("[", i)
    data, i = dec.raw_decode(html, i)
    i = html.index("{", i)
    layout, _ = dec.raw_decode(html, i)
    j = html.index("Plotly.addFrames('formation4d-view', ") + len("Plotly.addFrames('formation4d-view', ")
    frames, _ = dec.raw_decode(html, j)
    return data, layout, frames


def test_view_embeds_the_trajectories_at_sampled_times(demo_dir, demo_data):
    data, layout, frames = _embedded((demo_dir / "view.html").read_text(encoding="utf-8"))
    meta = layout["meta"]["formation4d"]
    times = np.array(meta["times_s"])
    assert len(frames) == len(times) == plotting.VIEW_MAX_FRAMES
    assert times[0] == 0.0 and times[-1] == pytest.approx(demo_data.duration_s)
    tracks = _read_csv_oracle(demo_dir / "trajectories.csv")
    k = meta["uav_trace"]
    assert _decode(data[k]["customdata"]).tolist() == list(range(1, 11))
    for f in list(range(0, len(frames), 17)) + [len(frames) - 1]:
        fr = frames[f]
        assert fr["traces"] == [k] and fr["name"] == str(f)
        got = np.column_stack([_decode(fr["data"][0][c]) for c in "xyz"])
        want = np.array([_at(tracks[u], times[f]) for u in range(1, 11)])
        np.testing.assert_allclose(got, want, atol=1e-4)
        # markers coloured by the layer of the stage in flight; hover names the time
        stage = next(s for s in demo_data.stages if times[f] <= s["end_time_s"] + 1e-6)
        assert _decode(fr["data"][0]["marker"]["color"]).tolist() == stage["rising_numbers"]
        assert f"t {times[f]:.2f} s" in fr["data"][0]["hovertemplate"]
        assert "UAV %{customdata}" in fr["data"][0]["hovertemplate"]
    # one route trace per layer flown, each in its palette colour
    routes = [d for d in data if d.get("mode") == "lines"]
    pal = layer_palette(demo_data.max_rising)
    assert [d["line"]["color"] for d in routes] == [to_hex(c) for c in pal]
    assert len(layout["sliders"][0]["steps"]) == len(frames)
    assert [b["label"] for b in layout["updatemenus"][0]["buttons"]] == ["\u25b6 Play", "\u275a\u275a Pause"]


def _chromium(args, timeout=120):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium); .ci/run installs it")
    profile = tempfile.mkdtemp(prefix="f4d-chromium-")
    try:
        return subprocess.run(
            [
                str(CHROMIUM),
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={profile}",
                "--window-size=1200,900",
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def test_view_renders_in_headless_chromium(demo_dir, tmp_path):
    shot = tmp_path / "view.png"
    r = _chromium(["--virtual-time-budget=3000", f"--screenshot={shot}", (demo_dir / "view.html").as_uri()])
    assert shot.exists(), r.stderr[-2000:]
    img = imread(shot)
    assert img.shape[:2] == (900, 1200)
    frac = _non_background(img)
    assert 0.05 < frac < 0.95 and img[..., :3].std() > 0.05, f"screenshot looks blank ({frac:.3f} non-white)"
    # the WebGL scene drew the layer colours (not only the page chrome)
    for c in layer_palette(2):
        close = np.all(np.abs(img[..., :3] - np.array(c[:3])) < 0.1, axis=-1)
        assert close.sum() > 20, f"colour {to_hex(c)} not in the screenshot"


def test_view_plays_in_headless_chromium(demo_dir, demo_data, tmp_path):
    """Animate to the last frame in the browser and read the UAV trace's positions back from the DOM."""
    html = (demo_dir / "view.html").read_text(encoding="utf-8")
    last = plotting.VIEW_MAX_FRAMES - 1
    probe = (  # (animate's promise does not settle under --dump-dom, so read the state a second later)
        "<script>setTimeout(function(){var gd=document.getElementById('formation4d-view');"
        f"Plotly.animate(gd,['{last}'],{{frame:{{duration:0,redraw:true}},transition:{{duration:0}},mode:'immediate'}});"
        "setTimeout(function(){var k=gd.layout.meta.formation4d.uav_trace;var t=gd._fullData[k];"
        "var p=document.createElement('pre');p.id='probe';"
        "p.textContent=JSON.stringify({x:Array.from(t.x),y:Array.from(t.y),z:Array.from(t.z)});"
        "document.body.appendChild(p);},1000);},500);</script>"
    )
    page = tmp_path / "probe.html"
    page.write_text(html.replace("</body>", probe + "\n</body>"), encoding="utf-8")
    r = _chromium(["--virtual-time-budget=5000", "--dump-dom", page.as_uri()])
    dom = r.stdout
    assert '<pre id="probe">' in dom, r.stderr[-2000:]
    got = json.loads(dom.split('<pre id="probe">', 1)[1].split("</pre>", 1)[0].replace("&quot;", '"'))
    final = np.array([p[-1] for _, p in demo_data.waypoints])
    start = np.array([p[0] for _, p in demo_data.waypoints])
    assert np.abs(final - start).max() > 10  # the UAVs moved, so the check below means something
    np.testing.assert_allclose(np.column_stack([got["x"], got["y"], got["z"]]), final, atol=1e-4)


# ------------------------------------------------------------------------------------------ plot command


def test_plot_command_writes_into_an_existing_folder(demo_dir, tmp_path, capsys):
    d = tmp_path / "p"
    d.mkdir()
    for name in ("trajectories.csv", "plan.json"):
        shutil.copy(demo_dir / name, d / name)
    assert main(["plot", str(d)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"wrote 6 files to {d} in ")
    assert sorted(p.name for p in (d / "figures").iterdir()) == sorted(FIGURES)
    assert (d / "view.html").exists()
    assert not list(tmp_path.glob(".formation4d-*"))  # the staging folder is gone


def test_plot_command_bad_input_exits_2_and_writes_nothing(demo_dir, tmp_path, capsys):
    assert main(["plot", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err == f"formation4d: error: {tmp_path / 'missing'}: no such folder\n"
    d = tmp_path / "q"
    d.mkdir()
    shutil.copy(demo_dir / "trajectories.csv", d / "trajectories.csv")
    doc = json.loads((demo_dir / "plan.json").read_text())
    doc["scenario"]["n_uavs"] = 11
    (d / "plan.json").write_text(json.dumps(doc))
    assert main(["plot", str(d)]) == 2
    assert capsys.readouterr().err == (f"formation4d: error: {d / 'plan.json'}: 11 UAVs, but trajectories.csv has 10\n")
    assert sorted(p.name for p in d.iterdir()) == ["plan.json", "trajectories.csv"]
    (d / "plan.json").unlink()
    assert main(["plot", str(d)]) == 2
    assert capsys.readouterr().err == f"formation4d: error: {d / 'plan.json'}: no such file\n"


def test_missing_plot_libraries_is_one_line_not_a_traceback(demo_dir, tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "plotly" else real(name, *a))
    # issue 12: demo plans and writes anyway, says the figures were skipped and how to get them, exit 0
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    assert capsys.readouterr().err == (
        "note: figures skipped (plotly not installed); for figures and view.html: "
        "pip install 'formation4d[plot]', then formation4d plot DIR\n"
    )
    assert (tmp_path / "d" / "trajectories.csv").exists() and not (tmp_path / "d" / "figures").exists()
    # asked for explicitly (plan --figures), missing libraries are still exit 2 before any work
    assert main(["plan", str(demo_dir / "trajectories.csv"), "--figures", "--out", str(tmp_path / "e")]) == 2
    assert main(["plot", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err.endswith(
        "formation4d: error: figures need plotly: pip install 'formation4d[plot]' (or pass --no-figures)\n"
    )
    assert not (tmp_path / "e").exists()
