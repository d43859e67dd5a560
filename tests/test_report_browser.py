"""report.html in a real browser (headless Chromium over the DevTools pipe): what a
person sees (the best trial's row, every plot drawn), sorting by a click and by the
address, nothing loaded from the network, and payloads that stay text."""

from __future__ import annotations

import pytest
from chromium_cdp import Chromium, find_chromium
from report_runs import PAYLOADS, hostile_run, vpr_run

from vprsearch.report import write_report

CHROMIUM = find_chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium installed (Debian: apt-get install -y chromium); the browser test is skipped"
)
FIGURES = {"fig-score", "fig-parallel", "fig-pareto", "fig-curves", "fig-pr"}


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    assert CHROMIUM is not None
    b = Chromium(CHROMIUM, tmp_path_factory.mktemp("profile"))
    yield b
    b.close()


@pytest.fixture(scope="module")
def vpr_page(tmp_path_factory):
    run = vpr_run(tmp_path_factory.mktemp("runs"), n=14)
    return write_report(run).as_uri()


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    return hostile_run(tmp_path_factory.mktemp("hostile"))


def _column(browser: Chromium, key: str) -> list:
    """The sort values of column ``key`` of the trial table, top to bottom."""
    return browser.evaluate(
        f"""(() => {{ const ths = [...document.querySelectorAll('#trials thead th')];
        const j = ths.findIndex(th => th.dataset.key === {key!r});
        return [...document.querySelectorAll('#trials tbody tr')].map(tr => {{
            const v = tr.cells[j].dataset.v; return v === undefined ? null : Number(v); }}); }})()"""
    )


def test_the_best_row_and_every_plot_are_visible_and_nothing_comes_from_the_network(browser, vpr_page, tmp_path):
    browser.events.clear()
    browser.open(vpr_page)
    best = browser.evaluate("JSON.parse(document.getElementById('report-data').textContent).best")
    row = browser.evaluate(
        f"(() => {{ const r = document.getElementById('trial-{best}'); const b = r.getBoundingClientRect();"
        " return [r.className, [...r.cells].slice(0, 2).map(c => c.textContent), b.height > 0,"
        " document.querySelector('#trials tbody tr') === r]; })()"
    )
    assert row == ["best", ["1", str(best)], True, True]
    answer = browser.evaluate("document.getElementById('answer').innerText")
    assert f"Best: trial {best}" in answer and "indistinguishable" in answer
    figs = browser.evaluate(
        "[...document.querySelectorAll('figure')].map(f => [f.id, f.querySelector('img').naturalWidth,"
        " f.querySelector('img').naturalHeight, f.querySelector('img').getBoundingClientRect().width])"
    )
    assert {f[0] for f in figs} == FIGURES
    assert all(w > 200 and h > 100 and shown > 100 for _, w, h, shown in figs), figs
    assert "raw pixels" in browser.evaluate("document.body.innerText")
    urls = browser.requested_urls()
    assert urls and all(u.startswith(("file:", "data:")) for u in urls), urls
    assert (
        browser.evaluate("performance.getEntriesByType('resource').filter(e => !/^(data|file):/.test(e.name)).length")
        == 0
    )
    browser.screenshot(tmp_path / "report.png")  # kept by pytest's tmp folders, for a look


def test_a_click_sorts_and_the_address_sorts_on_load(browser, vpr_page):
    browser.open(vpr_page)
    browser.evaluate("document.querySelector('#trials th[data-key=\"params.lr\"]').click()")
    lr = _column(browser, "params.lr")
    assert lr == sorted(lr) and len(set(lr)) > 5
    assert browser.evaluate("location.hash") == "#sort=params.lr"
    browser.evaluate("document.querySelector('#trials th[data-key=\"params.lr\"]').click()")
    assert _column(browser, "params.lr") == sorted(lr, reverse=True)
    browser.open(vpr_page + "#sort=-seconds")
    seconds = _column(browser, "seconds")
    assert seconds == sorted(seconds, reverse=True) and seconds[0] > seconds[-1]
    browser.open(vpr_page + "#sort=mixer_layers")  # a parameter without its params. prefix
    layers = _column(browser, "params.mixer_layers")
    assert layers == sorted(layers)


def _payload_effects(browser: Chromium) -> list:
    return browser.evaluate(
        "[document.title, document.getElementsByTagName('pwned-choice').length, typeof window.pwnedReason]"
    )


def test_payloads_in_a_space_name_a_choice_and_a_failure_stay_text(browser, hostile):
    page = write_report(hostile).as_uri()
    browser.open(page)
    title, elements, reason = _payload_effects(browser)
    assert title == f"{PAYLOADS['name']}: vprsearch report" and elements == 0 and reason == "undefined"
    text = browser.evaluate("document.body.innerText")
    assert PAYLOADS["choice"] in text and PAYLOADS["reason"] in text and PAYLOADS["name"] in text
    assert browser.evaluate("JSON.parse(document.getElementById('report-data').textContent).run") == PAYLOADS["name"]


def test_the_payload_check_sees_a_page_that_does_not_escape(browser, hostile, tmp_path, monkeypatch):
    """The check above would fail on a page that forgot to escape (a check of the check)."""
    import vprsearch.report.html as page_html

    monkeypatch.setattr(page_html, "esc", str)
    for module in ("run_page", "comparison"):
        monkeypatch.setattr(f"vprsearch.report.{module}.esc", str)
    html_text = write_report(hostile, out=tmp_path / "raw.html").read_text()
    # the CSP would stop an external load, not an inline payload: take it out to see them all
    (tmp_path / "raw.html").write_text(html_text.replace("Content-Security-Policy", "x-none"))
    browser.open((tmp_path / "raw.html").as_uri())
    title, elements, _reason = _payload_effects(browser)
    assert title.startswith("pwned") or elements > 0
