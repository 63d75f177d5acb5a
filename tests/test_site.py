"""The leaderboard web site (`leaderboard/site.py`): cells against hand-computed values, a
self-contained folder, `egotraj-bench site`, and the pages driven in headless Chromium
(sort a column, filter, follow a cell to its records, a screenshot). The browser tests need
Debian's `chromium` and `chromium-driver` and Selenium; without them they skip, saying so."""

from __future__ import annotations

import io
import os
import re
import shutil
from pathlib import Path

import pytest
from egotraj_bench.leaderboard import long_frame, site
from egotraj_bench.leaderboard.aggregate import read_folder
from PIL import Image

from egotraj_bench.cli import main
from egotraj_bench.records import record_path, write_record
from tests.test_leaderboard import FOLDS, SUITE, make_record

REPO = Path(__file__).resolve().parents[1]
BOARD = REPO / "leaderboard"


def board_records() -> list[dict]:
    """cv: three seeds, one result (deterministic); tutr: three seeds on every fold, fold i
    seed s at 1 + i/10 + s/10 (so the AVG per seed is 1.2 + s/10); kalman: Hotel only."""
    records = []
    for seed in (0, 1, 2):
        for i, fold in enumerate(FOLDS):
            records.append(make_record("cv", fold, 2.0 + i / 10, seed=seed))
            record = make_record("tutr", fold, 1.0 + i / 10 + seed / 10, seed=seed, budget="cpu")
            record["training"] = {"epochs_run": 4, "best_epoch": 3, "stopped_early": True,
                                  "val_curve": [1.5, 1.2, 1.1, 1.15]}
            records.append(record)
    records.append(make_record("kalman", FOLDS[1], 0.5))
    records.append(make_record("cv", "EgoSim-Crowd-v1", 0.7))
    return records


@pytest.fixture
def results(tmp_path: Path) -> Path:
    folder = tmp_path / "my_results"
    for record in board_records():
        write_record(record, record_path(folder, record["benchmark"], record["predictor"], "test", record["seed"],
                                         record["job_key"]))
    return folder


def test_cells_give_mean_std_seeds_and_their_records():
    long = long_frame(board_records())
    boards = {board["title"]: board for board in site.board_tables(long)}
    suite = boards[SUITE]
    assert [c["name"] for c in suite["columns"]][-1] == "AVG"
    rows = {row["label"]: row for row in suite["rows"]}
    assert list(rows) == ["cv", "kalman", "tutr"]
    avg = rows["tutr"]["cells"][-1]
    # AVG per seed: 1.2, 1.3, 1.4 -> 1.30 ± 0.10; FDE twice that
    assert (avg["ade_text"], avg["fde_text"], avg["seeds"]) == ("1.30 ± 0.10", "2.60 ± 0.20", "3 seeds")
    assert len(avg["records"]) == 15  # five folds x three seeds
    hotel = rows["tutr"]["cells"][1]
    assert (hotel["ade_text"], hotel["seeds"]) == ("1.20 ± 0.10", "3 seeds") and len(hotel["records"]) == 3
    assert rows["cv"]["cells"][0]["ade_text"] == "2.00" and rows["cv"]["cells"][0]["seeds"] == "3 seeds, deterministic"
    assert rows["kalman"]["cells"][0] is None and rows["kalman"]["cells"][1]["seeds"] == "1 seed"
    assert rows["kalman"]["cells"][-1] is None  # one fold: no AVG
    assert rows["tutr"]["family"] == "tutr" and rows["cv"]["family"] == "classical"


def test_the_training_curve_is_an_inline_svg_with_the_kept_epoch():
    svg = site.curve_svg([2.0, 1.0, 1.5], best_epoch=2, width=104, height=24)
    points = re.search(r'points="([^"]+)"', svg).group(1).split()
    assert points == ["4.0,4.0", "52.0,20.0", "100.0,12.0"]  # x over the epochs, y from max (top) to min
    assert 'cx="52.0" cy="20.0"' in svg and "3 epochs" in svg
    assert site.curve_svg([1.0]) == "" and site.curve_svg(None) == ""


def build(results: Path, out: Path) -> Path:
    return site.build_from_folder(results, out)


def test_the_site_is_self_contained_and_every_cell_links_to_its_records(results, tmp_path):
    index = build(results, tmp_path / "site")
    folder = index.parent
    assert sorted(p.name for p in folder.iterdir()) == ["figures", "glossary.html", "index.html", "records.html",
                                                        "report.html", "site.css", "site.js"]
    pages = {p.name: p.read_text() for p in folder.glob("*.html")}
    for name, text in pages.items():
        assert not re.search(r'(src|href)="(https?:)?//', text), name  # nothing from the network
        for target in re.findall(r'(?:src|href)="([^"#]+)', text):
            assert (folder / target).exists(), (name, target)
    records = pages["records.html"]
    links = re.findall(r'href="records.html#([\w-]+)"', pages["index.html"])
    assert len(links) == 5 + 1 + 5 + 1 + 1 + 1  # cv folds + AVG, tutr folds + AVG, kalman Hotel, Crowd cv
    for cell in links:
        assert f'id="{cell}"' in records
    long = long_frame(read_folder(results))
    for key in long["job_key"]:
        assert f'id="r-{key}"' in records
    assert "validation minADE@20 per epoch" in records and "<svg" in records
    assert len(re.findall(r'<img src="figures/', pages["index.html"])) == len(list((folder / "figures").glob("*.png")))


def test_egotraj_bench_site_writes_the_folder_and_refuses_a_missing_results_folder(results, tmp_path, capsys):
    assert main(["site", "--results-dir", str(results), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "index.html").is_file() and "file://" in capsys.readouterr().out
    assert main(["site", "--results-dir", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: results folder") and "Traceback" not in err
    (tmp_path / "file").write_text("x")
    assert main(["site", "--results-dir", str(results), "--out", str(tmp_path / "file")]) == 2


def test_the_committed_site_shows_the_committed_main_tables():
    """Every cell of LEADERBOARD.md's main tables is the site's cell at two decimals (the live
    board's records: those its live entries claim; the frozen ones are its history's)."""
    from egotraj_bench.leaderboard import runfile, tables

    live = runfile.documents(runfile.load(BOARD / "runs.toml"))[0]
    assert live.path == BOARD / "LEADERBOARD.md"
    long = live.long
    text = live.path.read_text()
    shown = {}
    for grid in tables.grids(long, "minADE@20", "minFDE@20"):
        for row in grid.ade.index:
            for column in grid.ade.columns:
                if grid.ade.notna().loc[row, column]:
                    shown[(grid.title, row, column)] = f"{grid.ade.loc[row, column]:.2f}"
    boards = site.board_tables(long)
    cells = {(b["title"], r["label"], c["id"]): cell["ade_text"].split(" ")[0]
             for b in boards for r in b["rows"] for c, cell in zip(b["columns"], r["cells"], strict=True) if cell}
    assert cells == shown
    assert all(value in text for value in shown.values())


# ---------------------------------------------------------------------------- browser
@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e '.[dev]')")
    from selenium.webdriver.chrome.service import Service

    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if not binary or not driver_path:
        pytest.skip("no Chromium here (apt-get install chromium chromium-driver; .ci/run does where it can)")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1200,800", "--allow-file-access-from-files"):
        options.add_argument(argument)
    try:
        driver = webdriver.Chrome(service=Service(driver_path), options=options)
    except Exception as exc:  # a broken install: say why rather than fail every test
        pytest.skip(f"Chromium did not start: {exc}")
    yield driver
    driver.quit()


def column_values(driver, table, column: int) -> list[str]:
    rows = table.find_elements("css selector", "tbody tr")
    return [row.find_elements("css selector", "th, td")[column].get_attribute("data-value") for row in rows]


def numbers(values: list[str]) -> list[float | None]:
    return [float(v) if v else None for v in values]


def test_in_a_browser_sort_filter_and_follow_a_cell_to_its_records(browser, results, tmp_path):
    from selenium.webdriver.support.ui import Select

    index = build(results, tmp_path / "site")
    browser.get(index.resolve().as_uri())
    table = browser.find_element("css selector", f'section[data-unit="{SUITE}"] table')
    headers = table.find_elements("css selector", "thead th")
    hotel = [h.text for h in headers].index("Hotel (n=40)")
    headers[hotel].find_element("tag name", "button").click()
    # Hotel: kalman 0.50, tutr 1.20 (seed mean), cv 2.10; ascending
    assert numbers(column_values(browser, table, hotel)) == pytest.approx([0.5, 1.2, 2.1])
    assert headers[hotel].get_attribute("aria-sort") == "ascending"
    headers[hotel].find_element("tag name", "button").click()
    assert numbers(column_values(browser, table, hotel)) == pytest.approx([2.1, 1.2, 0.5])
    eth = hotel - 1  # kalman has no ETH record: last in both directions
    headers[eth].find_element("tag name", "button").click()
    assert numbers(column_values(browser, table, eth)) == [pytest.approx(1.1), pytest.approx(2.0), None]
    headers[eth].find_element("tag name", "button").click()
    assert numbers(column_values(browser, table, eth)) == [pytest.approx(2.0), pytest.approx(1.1), None]
    headers[0].find_element("tag name", "button").click()
    assert column_values(browser, table, 0) == ["cv", "kalman", "tutr"]

    Select(browser.find_element("id", "family-filter")).select_by_value("tutr")
    visible = [row.get_attribute("data-family") for row in table.find_elements("css selector", "tbody tr")
               if row.is_displayed()]
    assert visible == ["tutr"]
    Select(browser.find_element("id", "unit-filter")).select_by_value(SUITE)
    sections = browser.find_elements("css selector", "section.board")
    assert [s.get_attribute("data-unit") for s in sections if s.is_displayed()] == [SUITE]
    Select(browser.find_element("id", "family-filter")).select_by_value("")

    tutr = next(row for row in table.find_elements("css selector", "tbody tr")
                if row.get_attribute("data-family") == "tutr")
    link = tutr.find_elements("css selector", "td a")[hotel - 2]
    assert link.text == "1.20 ± 0.10"
    target = link.get_attribute("href").split("#")[1]
    link.click()
    assert browser.current_url.endswith(f"records.html#{target}")
    section = browser.find_element("id", target)
    keys = {r["job_key"] for r in board_records() if r["predictor"] == "tutr" and r["benchmark"] == FOLDS[1]}
    shown = {a.get_attribute("id").removeprefix("r-") for a in section.find_elements("css selector", "article")}
    assert shown == keys and section.is_displayed()
    assert "seed 0" in section.text and "abcdef1234567" in section.text  # provenance: the git revision
    assert len(section.find_elements("css selector", "svg.curve")) == 3

    shot = tmp_path / "site.png"
    browser.get(index.resolve().as_uri())
    assert browser.save_screenshot(str(shot)) and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_in_a_browser_the_committed_site_sorts_its_avg_column(browser, tmp_path):
    """The committed records' site (document and figures from the committed files), sorted by
    the first suite's AVG; EGOTRAJ_SITE_SCREENSHOT=PATH keeps the screenshot (docs/site.png)."""
    long = long_frame(BOARD / "results")
    index = site.build(long, tmp_path / "site", (BOARD / "LEADERBOARD.md").read_text(),
                       (BOARD / "RUNS.md").read_text(), records=read_folder(BOARD / "results"), figures_from=BOARD,
                       results_dir=BOARD / "results")
    browser.get(index.resolve().as_uri())
    table = browser.find_element("css selector", "section.board table")
    headers = table.find_elements("css selector", "thead th")
    avg = [h.text for h in headers].index("AVG")
    headers[avg].find_element("tag name", "button").click()
    values = numbers(column_values(browser, table, avg))
    present = [v for v in values if v is not None]
    assert present == sorted(present) and values[:len(present)] == present
    shot = Path(os.environ.get("EGOTRAJ_SITE_SCREENSHOT") or tmp_path / "site.png")
    image = Image.open(io.BytesIO(browser.get_screenshot_as_png()))
    assert image.size[0] >= 1000
    image.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE).save(shot, optimize=True)  # small, for docs/


def test_the_run_file_render_writes_the_site_beside_its_leaderboard(results, tmp_path):
    from egotraj_bench.leaderboard import runfile

    path = tmp_path / "runs.toml"
    path.write_text('[defaults]\nresults_dir = "my_results"\nleaderboard = "board/LEADERBOARD.md"\nsite = "web"\n\n'
                    '[[entry]]\nname = "crowd"\nbenchmarks = ["EgoSim-Crowd-v1"]\npredictors = ["cv"]\n')
    run_file = runfile.load(path)
    assert run_file.site == (tmp_path / "web").resolve()
    runfile.write_leaderboard(run_file)
    drawn = sorted(p.name for p in (tmp_path / "board").glob("*.png"))
    assert drawn and sorted(p.name for p in (tmp_path / "web" / "figures").glob("*.png")) == drawn  # copied
    index = (tmp_path / "web" / "index.html").read_text()
    assert "**How far" not in index and "records.html#c-" in index
    assert "How far <code>runs.toml</code> is" in (tmp_path / "web" / "report.html").read_text()
