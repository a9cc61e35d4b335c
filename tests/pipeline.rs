//! Integration tests: pipeline (report, plan, validate, calibrate).

use crate::common::{assert_bad_input, selfwire};
use crate::compare::{hand_culture, hand_network, observed_from, write};
use std::path::Path;

const CHROMIUM: &str = "/usr/bin/chromium";

#[test]
fn report_html_is_self_contained_and_shows_its_images_in_chromium() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    let net = hand_network(&c, 2, 3, 4);
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    write(d.path(), "sim.json", &net);
    let out = selfwire(d.path(), &["compare", "obs.json", "sim.json", "-o", "cmp.json", "--report", "report.html"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let html = std::fs::read_to_string(d.path().join("report.html")).unwrap();
    // Self-contained: every image is a data URL, nothing is fetched.
    assert_eq!(html.matches("<img ").count(), 2);
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 2);
    assert!(!html.contains("http://") && !html.contains("https://"));
    assert!(html.contains("Simulation seed 2"));
    if !Path::new(CHROMIUM).exists() {
        eprintln!("skipping the browser check: {CHROMIUM} not installed (apt-get install chromium)");
        return;
    }
    let script = crate::common::root().join("tests/peers/report_screenshot.sh");
    let shot = d.path().join("shot.png");
    let st = std::process::Command::new("bash")
        .arg(&script)
        .arg(d.path().join("report.html"))
        .arg(&shot)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let img = image::open(&shot).unwrap().to_rgb8();
    // The somata of the embedded network render are drawn in (200, 30, 30)
    // and the simulated bars in a light blue: both must be on the page.
    let count = |f: &dyn Fn(&image::Rgb<u8>) -> bool| img.pixels().filter(|p| f(p)).count();
    let red = count(&|p| p[0] > 170 && p[1] < 70 && p[2] < 70);
    let blue = count(&|p| p[2] > 180 && p[0] < 200 && p[0] + 20 < p[2]);
    assert!(red > 500, "soma pixels {red}: network image not shown");
    assert!(blue > 5000, "blue pixels {blue}: plots not shown");
}

#[test]
fn plan_and_calibrate_reject_bad_arguments() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "c.json", &c);
    write(d.path(), "empty.json", &selfwire::Culture::new(100.0, 100.0));
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    std::fs::write(d.path().join("m.toml"), "seed = 1\n[[culture]]\npath = \"obs.json\"\n").unwrap();
    std::fs::write(d.path().join("bad.toml"), "seeds = 1\n").unwrap();
    let cases: [(&[&str], &str); 8] = [
        (&["plan", "c.json", "--spacings", "5,10", "--objective", "min-cost", "-o", "p.json"], "unknown objective"),
        (&["plan", "c.json", "--spacings", "5,abc", "-o", "p.json"], "--spacings"),
        (&["plan", "empty.json", "--spacings", "5,10", "-o", "p.json"], "no somata"),
        (&["plan", "missing.json", "--spacings", "5", "-o", "p.json"], "missing.json"),
        (&["calibrate", "obs.json", "--fit", "lc,colour", "-o", "p.json"], "--fit"),
        (&["calibrate", "c.json", "-o", "p.json"], "no \"observed\" block"),
        (&["validate", "m.toml", "-o", "p.json"], "at least two cultures"),
        (&["validate", "bad.toml", "-o", "p.json"], "bad.toml"),
    ];
    for (args, needle) in cases {
        let out = selfwire(d.path(), args);
        assert_bad_input(&out, needle);
        assert!(!d.path().join("p.json").exists(), "{args:?} wrote output");
    }
}
