"""The web front end in a real browser against the real service.

Debian's chromium (driven by playwright's sync API) talks to `tcsr serve` on
loopback (API + in-process worker, SQLite, a temporary artifact directory).
One tiny sample job (few frames, points and iterations) is submitted through
the page; the viewer is then checked on its result: the canvas is not blank,
the frame slider changes what is drawn, the number of morph targets equals the
number of frames, display modes and the picked-point marker work. API errors
must reach the page as readable messages. Screenshots of the main views go to
test-artifacts/web/.
"""

from __future__ import annotations

import io
import itertools
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from tests.conftest import ROOT, require

pytestmark = [pytest.mark.browser, pytest.mark.server]

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (software Vulkan).
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
ARTIFACTS = ROOT / "test-artifacts" / "web"
DIST = ROOT / "web" / "dist" / "index.html"
# The tiny sample job: small enough to finish in well under a minute on one CPU core.
SAMPLE = "cylinder"
SAMPLE_FRAMES = 4
SAMPLE_POINTS = 400
SAMPLE_ITERATIONS = 300
# A small network with a high learning rate: the patches open up into visible sheets
# within a few hundred iterations (seconds on one core). Typed into the form.
TINY = {"model.n_patches": "4", "model.code_size": "32", "model.encoder_widths": "16, 32",
        "model.decoder_widths": "32, 32", "sampling.points_per_frame": "300",
        "sampling.atlas_points": "200",
        "outputs.eval_points": "400", "losses.rigid_copies": "2", "outputs.mesh_resolution": "10",
        "schedule.learning_rate": "0.01", "outputs.log_every": "10", "refine.steps": "20",
        # Every frame with any seam strain is weak (never poor): the quality
        # report's marks, banner and colours have something to show.
        "quality.strain_check": "0", "quality.strain_poor": "10"}
BACKGROUND = np.array([0xF4, 0xF5, 0xF7])

# Reads the viewer's WebGL canvas (preserveDrawingBuffer) scaled to 96 x 64 RGBA.
CANVAS_PIXELS = """() => {
  const v = window.__tcsr.viewer; v.renderNow();
  const o = document.createElement('canvas'); o.width = 96; o.height = 64;
  const ctx = o.getContext('2d'); ctx.drawImage(v.canvas, 0, 0, 96, 64);
  return Array.from(ctx.getImageData(0, 0, 96, 64).data);
}"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tcsr() -> Path:
    return Path(sys.executable).with_name("tcsr")


def _has_serve() -> bool:
    if not _tcsr().exists():
        return False
    r = subprocess.run([str(_tcsr()), "serve", "--help"], capture_output=True, text=True,
                       timeout=60)
    return r.returncode == 0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """`tcsr serve` on a free loopback port with a fresh data directory; yields its URL.

    TCSR_WEB_TEST_URL points the tests at a service that is already running instead.
    """
    require(DIST.exists(), f"the front end is not built ({DIST} missing: cd web && npm run build)")
    if os.environ.get("TCSR_WEB_TEST_URL"):
        yield os.environ["TCSR_WEB_TEST_URL"].rstrip("/")
        return
    require(_has_serve(), "`tcsr serve` is not available")
    data = tmp_path_factory.mktemp("tcsr-web-data")
    port = _free_port()
    env = {**os.environ, "TCSR_DATA_DIR": str(data), "OMP_NUM_THREADS": "1",
           "TCSR_DATABASE_URL": "", "TCSR_BROKER_URL": "memory://", "TCSR_TOKENS": ""}
    log = (data / "serve.log").open("w")
    proc = subprocess.Popen([str(_tcsr()), "serve", "--host", "127.0.0.1", "--port", str(port)],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"tcsr serve exited with {proc.returncode}: "
                            f"{(data / 'serve.log').read_text()[-2000:]}")
            try:
                if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("tcsr serve did not become healthy within 60 s")
            time.sleep(0.3)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    require(Path(CHROMIUM).exists(), f"chromium not found at {CHROMIUM}")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser) -> Iterator[object]:
    context = browser.new_context(viewport={"width": 1200, "height": 1000})
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.page_errors = errors
    yield pg
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def _shot(pg, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    pg.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def _pixels(pg) -> np.ndarray:
    return np.array(pg.evaluate(CANVAS_PIXELS), dtype=np.int16).reshape(64, 96, 4)[..., :3]


def _foreground(img: np.ndarray) -> np.ndarray:
    """(64, 96) bool: pixels that differ from the viewer's background colour."""
    return np.abs(img - BACKGROUND).sum(axis=2) > 24


@pytest.fixture(scope="module")
def sample_job(server: str, browser) -> dict:
    """Submit the tiny sample through the page and wait until the page says it succeeded."""
    context = browser.new_context(viewport={"width": 1200, "height": 1000})
    pg = context.new_page()
    try:
        pg.goto(f"{server}/")
        pg.wait_for_selector(f"[data-testid=sample-{SAMPLE}]", timeout=30_000)
        _shot(pg, "1-submit")
        pg.fill("#param-schedule-iterations", str(SAMPLE_ITERATIONS))
        pg.click("details > summary")
        for name, value in TINY.items():
            pg.fill(f"#param-{name.replace('.', '-')}", value)
        pg.fill("[data-testid=sample-frames]", str(SAMPLE_FRAMES))
        pg.fill("[data-testid=sample-points]", str(SAMPLE_POINTS))
        pg.click(f"[data-testid=sample-{SAMPLE}]")
        pg.wait_for_url("**/#/jobs/*", timeout=30_000)
        job_id = pg.url.rsplit("/", 1)[-1]
        seen: list[float] = []
        deadline = time.monotonic() + 150
        shot_running = False
        while True:
            state = pg.evaluate("() => { const j = window.__tcsr?.job?.job;"
                                " return j ? [j.status, Number(document.querySelector("
                                "'[data-testid=job-progress]').value)] : null; }")
            if state:
                seen.append(state[1])
                if state[0] == "running" and not shot_running and state[1] > 0:
                    _shot(pg, "2-job-running")
                    shot_running = True
                if state[0] in ("succeeded", "failed", "canceled"):
                    break
            assert time.monotonic() < deadline, f"the job did not finish in time: {state}"
            pg.wait_for_timeout(500)
        body = pg.inner_text("body")
        assert state[0] == "succeeded", f"the job ended {state[0]}: {body[:2000]}"
        pg.wait_for_function("window.__tcsr?.viewer?.ready", timeout=60_000)
        pg.wait_for_timeout(300)
        _shot(pg, "3-job-done")
        return {"id": job_id, "progress_seen": seen, "page_text": body}
    finally:
        context.close()


def test_sample_job_submitted_through_the_page_finishes(server: str, sample_job: dict) -> None:
    job = httpx.get(f"{server}/api/v1/jobs/{sample_job['id']}", timeout=10).json()
    assert job["status"] == "succeeded"
    assert job["n_frames"] == SAMPLE_FRAMES
    assert job["total_iterations"] == SAMPLE_ITERATIONS + int(TINY["refine.steps"])
    seen = sample_job["progress_seen"]
    assert seen[-1] == 100
    assert all(b >= a for a, b in itertools.pairwise(seen)), \
        f"the progress bar went backwards: {seen}"
    assert "succeeded" in sample_job["page_text"]


def test_viewer_draws_the_animated_mesh(server: str, sample_job: dict, page) -> None:
    job = httpx.get(f"{server}/api/v1/jobs/{sample_job['id']}", timeout=10).json()
    page.goto(f"{server}/#/jobs/{sample_job['id']}")
    page.wait_for_function("window.__tcsr?.viewer?.ready", timeout=60_000)
    assert page.evaluate("__tcsr.viewer.morphTargetCount") == job["n_frames"] == SAMPLE_FRAMES
    assert page.evaluate("__tcsr.viewer.frameCount") == SAMPLE_FRAMES
    # The loss curves were drawn from the job's history.
    assert page.evaluate("window.__tcsr.job.chart.pointCount") > 0

    first = _pixels(page)
    fg = _foreground(first)
    assert fg.mean() > 0.02, f"the canvas is (nearly) blank: {fg.mean():.4f} of pixels drawn"

    slider = page.locator("[data-testid=frame-slider]")
    slider.fill(str(SAMPLE_FRAMES - 1))
    page.wait_for_function(f"__tcsr.viewer.frame === {SAMPLE_FRAMES - 1}")
    assert page.inner_text(".frame-label").startswith(f"{SAMPLE_FRAMES} / {SAMPLE_FRAMES}")
    # The slider sets the mixer's time to that frame's key in the GLB's clip exactly:
    # the weights are one-hot on the frame, with no blend of its neighbours.
    time, keys, weights = page.evaluate(
        "(() => { const v = __tcsr.viewer, p = v.playback; return [p.action.time,"
        " p.frameTimes, Array.from(v.mesh.morphTargetInfluences)]; })()")
    assert len(keys) == SAMPLE_FRAMES and time == keys[-1]
    assert weights == [0] * (SAMPLE_FRAMES - 1) + [1]
    last = _pixels(page)
    changed = (np.abs(last - first).sum(axis=2) > 24).mean()
    assert changed > 0.005, f"moving the frame slider changed only {changed:.4f} of the pixels"
    _shot(page, "4-viewer-last-frame")
    slider.fill("0")
    page.wait_for_function("__tcsr.viewer.frame === 0")
    again = _pixels(page)
    assert np.abs(again - first).max() <= 8, "frame 0 is not drawn the same way twice"

    # Display modes draw differently from the checkerboard texture.
    for mode in ("patch", "correspondence"):
        page.select_option("[data-testid=display-mode]", mode)
        img = _pixels(page)
        assert (np.abs(img - first).sum(axis=2) > 24).mean() > 0.01, f"mode {mode} drew the same"
        _shot(page, f"5-mode-{mode}")
    page.select_option("[data-testid=display-mode]", "texture")

    # The input point cloud of the current frame.
    page.wait_for_function("__tcsr.viewer.pointClouds && __tcsr.viewer.pointClouds.length === "
                           f"{SAMPLE_FRAMES}", timeout=30_000)
    page.check("[data-testid=show-points]")
    with_points = _pixels(page)
    assert np.abs(with_points - first).sum(axis=2).max() > 24, "the point overlay drew nothing"
    n_points = page.evaluate("__tcsr.viewer.pointsObject.geometry.attributes.position.count")
    assert n_points == SAMPLE_POINTS
    page.uncheck("[data-testid=show-points]")

    # Click a drawn surface pixel: a marker appears and follows the point. The
    # pixel deepest inside the drawn region, so thin patches are hit too.
    depth = distance_transform_edt(fg)
    y, x = np.unravel_index(np.argmax(depth), depth.shape)
    box = page.locator("[data-testid=viewer-canvas] canvas").bounding_box()
    page.mouse.click(box["x"] + (x + 0.5) / 96 * box["width"],
                     box["y"] + (y + 0.5) / 64 * box["height"])
    page.wait_for_function("__tcsr.viewer.picked !== null", timeout=5000)
    p0 = np.array(page.evaluate("__tcsr.viewer.pickedPosition().toArray()"))
    slider.fill(str(SAMPLE_FRAMES - 1))
    page.wait_for_function(f"__tcsr.viewer.frame === {SAMPLE_FRAMES - 1}")
    p1 = np.array(page.evaluate("__tcsr.viewer.pickedPosition().toArray()"))
    path = np.array(page.evaluate("__tcsr.viewer.trajectoryPoints.map(p => p.toArray())"))
    assert path.shape == (SAMPLE_FRAMES, 3)
    np.testing.assert_allclose(path[0], p0, atol=1e-4)
    np.testing.assert_allclose(path[-1], p1, atol=1e-4)
    assert np.linalg.norm(p1 - p0) > 0, "the marker did not move with the surface"
    _shot(page, "6-viewer-marker")

    # Play advances the frames.
    page.click("[data-testid=play]")
    page.wait_for_function(f"__tcsr.viewer.playing && __tcsr.viewer.frame !== {SAMPLE_FRAMES - 1}",
                           timeout=10_000)
    page.click("[data-testid=play]")
    assert page.evaluate("__tcsr.viewer.playing") is False

    # Download links for every asset the API lists.
    assets = job["assets"]
    assert "animation.glb" in assets
    hrefs = page.eval_on_selector_all("[data-testid=downloads] a", "as => as.map(a => a.href)")
    for name in assets:
        assert any(h.endswith(f"/assets/{name}") for h in hrefs), f"no download link for {name}"
    # Each link is labelled with /info's description of that asset.
    described = httpx.get(f"{server}/api/v1/info", timeout=10).json()["assets"]
    labels = dict(zip(hrefs, page.eval_on_selector_all(
        "[data-testid=downloads] a", "as => as.map(a => a.innerText)"), strict=True))
    for name in ("animation.glb", "input.npz", "frames/0.glb"):
        label = labels[next(h for h in hrefs if h.endswith(f"/assets/{name}"))]
        assert label.startswith(described.get(name, described["frames/{k}.glb"])["description"])
    glb = httpx.get(hrefs[[h.endswith("animation.glb") for h in hrefs].index(True)], timeout=30)
    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
    # Metrics (the sample has ground truth), each with its meaning and unit
    # (docs/evaluation.md) as a short label and a tooltip.
    assert set(job["metrics"]) >= {"sL2", "rank", "AUC", "CD"}, job["metrics"]
    assert page.locator("[data-testid=metrics] tr").count() >= len(job["metrics"])
    explained = {"sL2": ("error × 10³", "normalised size"),
                 "rank": ("% of vertices closer", "closer to the true correspondence"),
                 "AUC": ("area under PCK, %", "PCK curve"),
                 "CD": ("Chamfer distance × 10³", "Chamfer distance"),
                 "pairs": ("frame pairs", "frame pairs")}
    for name, (label, meaning) in explained.items():
        if name not in job["metrics"]:
            continue
        th = page.locator(f"[data-testid=metrics] tr[data-metric={name}] th")
        assert label in th.inner_text(), (name, th.inner_text())
        assert meaning in (th.get_attribute("title") or ""), (name, th.get_attribute("title"))


def test_viewer_shows_the_quality_report(server: str, sample_job: dict, page) -> None:
    job = httpx.get(f"{server}/api/v1/jobs/{sample_job['id']}", timeout=10).json()
    quality = job["quality"]
    assert quality["verdict"] == "check" and quality["attempts"] == 1
    assert quality["weak_frames"] == list(range(SAMPLE_FRAMES))
    page.goto(f"{server}/#/jobs/{sample_job['id']}")
    page.wait_for_function("window.__tcsr?.viewer?.ready && __tcsr.viewer.quality",
                           timeout=60_000)
    banner = page.locator("[data-testid=quality]")
    assert banner.is_visible() and "Quality: check" in banner.inner_text()
    assert all(r in banner.inner_text() for r in quality["reasons"])
    # One mark per weak frame under the slider; a mark shows its frame.
    marks = page.locator("[data-testid=frame-marks] .frame-mark")
    assert marks.count() == SAMPLE_FRAMES
    marks.nth(2).click()
    page.wait_for_function("__tcsr.viewer.frame === 2")
    # Colour by the per-vertex strain: the legend says what it is, the colours
    # change, and every vertex reads its own value from quality.npz.
    before = _pixels(page)
    page.select_option("[data-testid=display-mode]", "quality")
    legend = page.locator("[data-testid=quality-legend]")
    assert legend.is_visible() and "Seam strain" in legend.inner_text()
    assert (np.abs(_pixels(page) - before).sum(axis=2) > 24).mean() > 0.01
    _shot(page, "7-mode-quality")
    url = f"{server}/api/v1/jobs/{sample_job['id']}/assets/quality.npz"
    with np.load(io.BytesIO(httpx.get(url, timeout=30).content)) as q:
        strain = q["strain"]
    shown = np.array(page.evaluate(
        "Array.from({length: __tcsr.viewer.mesh.geometry.attributes.position.count},"
        " (_, i) => __tcsr.viewer.strainAt(i))"))
    kept = strain[2][np.array(job_patch_ok(server, sample_job["id"]))]
    np.testing.assert_allclose(np.sort(shown), np.sort(kept.ravel()), rtol=1e-6, atol=1e-7)
    page.select_option("[data-testid=display-mode]", "texture")
    assert not legend.is_visible()


def job_patch_ok(server: str, job_id: str) -> list[bool]:
    report = httpx.get(f"{server}/api/v1/jobs/{job_id}/assets/report.json", timeout=10).json()
    return report["patch_ok"]


def test_jobs_list_shows_the_job(server: str, sample_job: dict, page) -> None:
    page.goto(f"{server}/#/jobs")
    row = page.locator(f"tr[data-job='{sample_job['id']}']")
    row.wait_for(timeout=10_000)
    assert "succeeded" in row.inner_text()
    assert row.locator("progress").get_attribute("value") == "100"
    # The status filter offers the statuses /info lists.
    statuses = httpx.get(f"{server}/api/v1/info", timeout=10).json()["statuses"]
    options = page.eval_on_selector_all("[data-testid=status-filter] option",
                                        "os => os.map(o => o.value)")
    assert options == ["", *statuses]
    _shot(page, "7-jobs")


def test_api_errors_reach_the_page_as_messages(server: str, page, tmp_path: Path) -> None:
    page.goto(f"{server}/")
    page.wait_for_selector("[data-testid=submit]")
    # A format the server does not read (not in /info's formats) is flagged before upload.
    mesh = tmp_path / "frame.off"
    mesh.write_text("OFF\n0 0 0\n")
    page.set_input_files("input.pick-files", [str(mesh)])
    assert "unknown extension" in page.inner_text("[data-testid=chosen]")
    # A frame file that is not a point cloud: the server's 400 names the file.
    bad = tmp_path / "frame_000.xyz"
    bad.write_text("this is not a point cloud\n")
    bad2 = tmp_path / "frame_001.xyz"
    bad2.write_text("1 2\n")
    page.set_input_files("input.pick-files", [str(bad), str(bad2)])
    page.click("[data-testid=submit]")
    msg = page.locator("[data-testid=message-error]").first
    msg.wait_for(timeout=30_000)
    text = msg.inner_text()
    assert "frame_00" in text, text
    assert "HTTP" not in text or ":" in text
    _shot(page, "8-error-bad-upload")

    # A bad parameter: the 422 names the parameter.
    page.fill("#param-schedule-iterations", "-5")
    page.click("[data-testid=submit]")
    page.wait_for_function("window.__tcsr.app.messages.length >= 2", timeout=30_000)
    text = page.locator("[data-testid=message-error]").last.inner_text()
    assert "iterations" in text, text
    assert page.url.endswith("/") or "#/jobs/" not in page.url

    # A job that does not exist.
    page.goto(f"{server}/#/jobs/00000000-0000-4000-8000-000000000000")
    page.locator("[data-testid=message-error]").first.wait_for(timeout=10_000)
    assert "no job" in page.locator("[data-testid=message-error]").first.inner_text().lower()
    _shot(page, "9-error-no-job")


def test_open_a_glb_page_shows_downloaded_files(server: str, sample_job: dict, page,
                                                tmp_path: Path) -> None:
    base = f"{server}/api/v1/jobs/{sample_job['id']}/assets"
    for name in ("animation.glb", "input.npz"):
        r = httpx.get(f"{base}/{name}", timeout=30)
        assert r.status_code == 200, r.text
        (tmp_path / name).write_bytes(r.content)
    page.goto(f"{server}/#/view")
    page.set_input_files("input.pick",
                         [str(tmp_path / "input.npz"), str(tmp_path / "animation.glb")])
    page.wait_for_function("window.__tcsr?.viewer?.ready && __tcsr.viewer.pointClouds",
                           timeout=30_000)
    assert page.evaluate("__tcsr.viewer.morphTargetCount") == SAMPLE_FRAMES
    sizes = page.evaluate("__tcsr.viewer.pointClouds.map(c => c.length / 3)")
    assert sizes == [SAMPLE_POINTS] * SAMPLE_FRAMES
    assert _foreground(_pixels(page)).mean() > 0.02
    # One frame's GLB (no morph targets, no animation clip) is shown as a still frame.
    one = tmp_path / "frame_0.glb"
    one.write_bytes(httpx.get(f"{base}/frames/0.glb", timeout=30).content)
    page.set_input_files("input.pick", [str(one)])
    page.wait_for_function("__tcsr.viewer.morphTargetCount === 0", timeout=30_000)
    assert page.evaluate("[__tcsr.viewer.frameCount, __tcsr.viewer.frame]") == [1, 0]
    assert _foreground(_pixels(page)).mean() > 0.02
    # A file that is not a GLB gets a message, not a blank page.
    junk = tmp_path / "broken.glb"
    junk.write_bytes(b"not a glb at all")
    page.set_input_files("input.pick", [str(junk)])
    msg = page.locator("[data-testid=message-error]").first
    msg.wait_for(timeout=10_000)
    assert "broken.glb" in msg.inner_text()


def test_restart_and_delete_from_the_jobs_list(server: str, sample_job: dict, page) -> None:
    """Runs last: it restarts the sample job, watches it finish again, then deletes it."""
    jid = sample_job["id"]
    page.on("dialog", lambda d: d.accept())
    before = httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).json()["timings"]
    page.goto(f"{server}/#/jobs")
    row = page.locator(f"tr[data-job='{jid}']")
    row.wait_for(timeout=10_000)
    row.locator("button[data-act=restart]").click()
    page.locator("[data-testid=message-ok]").first.wait_for(timeout=10_000)
    job = httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).json()
    assert job["status"] in ("queued", "running") or \
        job["timings"]["finished_at"] != before["finished_at"], "the restart did not happen"
    # The list refreshes itself while a job is active: it shows the job queued or running,
    # then succeeded again.
    page.wait_for_function(
        f"""() => {{ const r = document.querySelector("tr[data-job='{jid}']");
        return r && !r.innerText.includes('succeeded'); }}""", timeout=10_000)
    page.wait_for_function(
        f"""() => {{ const r = document.querySelector("tr[data-job='{jid}']");
        return r && r.innerText.includes('succeeded') &&
        r.querySelector('progress').value === 100; }}""", timeout=150_000)
    after = httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).json()
    assert after["status"] == "succeeded"
    assert after["timings"]["finished_at"] != before["finished_at"]
    page.locator(f"tr[data-job='{jid}'] button[data-act=delete]").click()
    page.locator(f"tr[data-job='{jid}']").wait_for(state="detached", timeout=10_000)
    assert httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).status_code == 404


def test_drop_frame_files_upload_and_cancel(server: str, page, tmp_path: Path) -> None:
    """Frame files dropped on the page are uploaded (progress shown); the job page cancels."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * np.pi, 300)
    files = []
    for k in range(3):  # a wobbling helix, 300 points per frame, named out of natural order
        pts = np.stack([np.cos(t), np.sin(t), 0.2 * t + 0.05 * k], 1)
        pts += rng.normal(0, 0.01, pts.shape)
        files.append({"name": f"scan{[10, 2, 1][k]}.xyz", "mimeType": "text/plain",
                      "text": "\n".join(" ".join(f"{v:.5f}" for v in p) for p in pts)})
    page.goto(f"{server}/")
    page.wait_for_selector("[data-testid=dropzone]")
    page.fill("#param-schedule-iterations", "100000")
    page.click("details > summary")
    for name, value in TINY.items():
        page.fill(f"#param-{name.replace('.', '-')}", value)
    page.evaluate("""(files) => {
      const dt = new DataTransfer();
      for (const f of files) dt.items.add(new File([f.text], f.name, {type: f.mimeType}));
      const dz = document.querySelector('[data-testid=dropzone]');
      dz.dispatchEvent(new DragEvent('drop', {dataTransfer: dt, bubbles: true, cancelable: true}));
    }""", files)
    chosen = page.inner_text("[data-testid=chosen]")
    assert chosen.startswith("3 files") and "scan1.xyz, scan2.xyz, scan10.xyz" in chosen, chosen
    page.click("[data-testid=submit]")
    page.wait_for_url("**/#/jobs/*", timeout=30_000)
    jid = page.url.rsplit("/", 1)[-1]
    job = httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).json()
    assert job["n_frames"] == 3
    assert job["total_iterations"] == 100000 + int(TINY["refine.steps"])
    page.wait_for_function("window.__tcsr?.job?.job?.status === 'running'",
                           timeout=60_000)
    page.locator(".job-actions button[data-act=cancel]").click()
    page.wait_for_function("window.__tcsr.job.job.status === 'canceled'", timeout=60_000)
    page.locator("[data-testid=job-status]", has_text="canceled").wait_for(timeout=5_000)
    _shot(page, "10-job-canceled")
    assert httpx.get(f"{server}/api/v1/jobs/{jid}", timeout=10).json()["status"] == "canceled"
