//! `vservo ethercat esi` on real vendors' ESI files (the trimmed fixtures of
//! `hal/tests/fixtures/esi/`, sources in its README): the device lists, a servo drive's
//! `[hal.ethercat.drive]` section read back by the controller's own configuration parser
//! into a drive profile the master can write, and an I/O terminal refused with what it lacks.
//! `vservo ethercat scan` against the emulator is tested in `sim-hal/tests/ethercat_veth.rs`
//! (the library call) and, here, its refusal without SOEM or an interface.

mod common;

use rt_controller::config::Config;
use std::process::{Command, Output};

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hal/tests/fixtures/esi/");

fn vservo(args: &[&str]) -> Output {
    Command::new(common::bin("vservo"))
        .args(args)
        .output()
        .expect("vservo runs")
}

fn fixture(name: &str) -> String {
    format!("{FIXTURES}{name}")
}

#[test]
fn the_device_lists_of_a_drive_vendor_and_an_io_vendor() {
    let out = vservo(&[
        "ethercat",
        "esi",
        &fixture("elmo_gold_ecat_00010420_v11.xml"),
    ]);
    let text = common::text(&out);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("Elmo Motion Control (vendor 0x0000009a): 3 devices"),
        "{text}"
    );
    assert!(
        text.contains("Gold EtherCAT GCON Drive Rev:0x00010420")
            && text.contains("product 0x00030924, revision 0x00010420"),
        "{text}"
    );
    let out = vservo(&["ethercat", "esi", &fixture("beckhoff_el1xxx.xml")]);
    let text = common::text(&out);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("EL1008") && text.contains("product 0x03f03052"),
        "{text}"
    );
}

#[test]
fn a_drives_section_is_a_configuration_the_controller_accepts() {
    let out = vservo(&[
        "ethercat",
        "esi",
        &fixture("elmo_gold_ecat_00010420_v11.xml"),
        "--product",
        "0x00030924",
    ]);
    let section = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{}", common::text(&out));
    assert!(section.contains("[hal.ethercat.drive]"), "{section}");
    let sim = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml"))
        .expect("config/sim.toml");
    let text = sim.replace("backend = \"sim\"", "backend = \"ethercat\"")
        + "\n[hal.ethercat]\ninterface = \"ecm0\"\n\n"
        + &section;
    let config = Config::parse(&text, "esi.toml").unwrap_or_else(|e| panic!("{e}\n{section}"));
    let profile = config
        .hal
        .ethercat
        .as_ref()
        .expect("[hal.ethercat]")
        .drive_profile("esi.toml")
        .expect("a drive profile");
    assert_eq!(profile.identity.vendor_id, 0x9A);
    assert_eq!(profile.identity.product_code, 0x0003_0924);
    assert_eq!(profile.revisions, (0x0001_0420, 0x0001_0420));
    let codec = profile.codec().expect("every object the controller needs");
    assert!(codec.missing().is_empty());
    assert!(
        codec.output_bytes >= 7 && codec.input_bytes >= 13,
        "{codec:?}"
    );
    // Cyclic synchronous velocity, set before the mapping.
    assert_eq!(profile.startup[0].object.index, 0x6060);
    assert_eq!(profile.startup[0].data, vec![9]);
}

#[test]
fn an_io_terminal_is_refused_naming_what_it_lacks_and_an_unknown_device_lists_the_known() {
    let out = vservo(&[
        "ethercat",
        "esi",
        &fixture("beckhoff_el1xxx.xml"),
        "--device",
        "EL1008",
    ]);
    let text = common::text(&out);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains("0x6040") && text.contains("0x6041") && text.contains("EL1008"),
        "{text}"
    );
    let out = vservo(&[
        "ethercat",
        "esi",
        &fixture("elmo_gold_ecat_00010420_v11.xml"),
        "--device",
        "no such drive",
    ]);
    let text = common::text(&out);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains("no such drive") && text.contains("Gold EtherCAT GCON Drive"),
        "{text}"
    );
}

#[test]
fn a_scan_of_a_missing_interface_says_why() {
    let out = vservo(&["ethercat", "scan", "--interface", "vservo-none0"]);
    let text = common::text(&out);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains("no such interface") || text.contains("built without SOEM"),
        "{text}"
    );
}
