//! The validation report as a page (`/validation`) reads well on a wide screen and on a
//! phone: its summary table fits the width, without horizontal overflow, in a real browser.

use std::time::Duration;

use anyhow::{ensure, Result};
use tests::browser::Browser;
use tests::{Server, TempDir};

#[test]
fn the_reports_summary_table_fits_at_1400_px_and_on_a_phone() -> Result<()> {
    let dir = TempDir::new("report-page");
    let server = Server::start(&dir, &[])?;
    // 1,400 px, and a phone's 390 x 844 CSS pixels.
    for (width, height) in [(1400, 900), (390, 844)] {
        let browser = Browser::start(width, height)?;
        browser.goto(&format!("{}/validation", server.url))?;
        browser.wait_until(
            "the summary table",
            "document.querySelector('main.report table') !== null",
            Duration::from_secs(10),
        )?;
        let m = browser.eval(
            "(() => { const t = document.querySelector('main.report table'); \
               const r = t.getBoundingClientRect(); \
               return [window.innerWidth, document.documentElement.scrollWidth, \
                       Math.ceil(r.right), t.rows.length]; })()",
        )?;
        let wide = browser.eval(
            "[document.body.scrollWidth, document.querySelector('main').scrollWidth, ...[...document.querySelectorAll('body *')].filter(e => e.scrollWidth > e.clientWidth + 1 && e.clientWidth > 0).slice(0, 6).map(e => e.tagName + ' ' + e.scrollWidth + '/' + e.clientWidth + ' ' + e.textContent.slice(0, 50))]",
        )?;
        let n = |i: usize| m[i].as_f64().unwrap_or(f64::NAN);
        let (inner, scroll, right, rows) = (n(0), n(1), n(2), n(3));
        ensure!(rows > 5.0, "the summary has {rows} rows");
        ensure!(
            right <= inner && scroll <= inner,
            "at {width} px the summary table ends at {right} px and the page scrolls to {scroll} px \
             (window {inner} px); wider than the window: {wide}"
        );
    }
    Ok(())
}
