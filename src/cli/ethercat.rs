//! `vservo ethercat`: the person setting up a cell's view of its EtherCAT line.
//!
//! - `esi`: a vendor's EtherCAT Slave Information file (ETG.2000): the devices it describes,
//!   or, for one CiA 402 drive, the `[hal.ethercat.drive]` section of the controller's
//!   configuration (identity, PDOs carrying the objects the controller needs, start-up SDOs),
//!   made by [`hal::ethercat::esi`];
//! - `scan`: what is on a live line (position, station address, identity, name, AL state,
//!   mailbox protocols, distributed clock) through SOEM, the way `ethercat slaves` or SOEM's
//!   slaveinfo lists it. Needs CAP_NET_RAW and a launcher built with `--features ethercat`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args as ClapArgs, Subcommand};
use hal::ethercat::esi;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// A vendor's ESI file: its devices, or with --device/--product the
    /// `[hal.ethercat.drive]` configuration section of that drive (on stdout).
    Esi(EsiArgs),
    /// The slaves on a live line: position, identity, name, state, mailbox, DC.
    Scan(ScanArgs),
}

#[derive(Debug, ClapArgs)]
pub struct EsiArgs {
    /// The ESI XML file (UTF-8 or ISO-8859-1).
    pub file: PathBuf,
    /// The device by name or type (case-insensitive).
    #[arg(long)]
    pub device: Option<String>,
    /// The device by product code (0x... or decimal).
    #[arg(long, value_parser = parse_u32)]
    pub product: Option<u32>,
}

#[derive(Debug, ClapArgs)]
pub struct ScanArgs {
    /// The network interface of the line.
    #[arg(long)]
    pub interface: String,
    /// Write the list as JSON to this file as well.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

fn parse_u32(s: &str) -> Result<u32, String> {
    esi::parse_number(s)
        .and_then(|v| u32::try_from(v).ok())
        .ok_or_else(|| format!("{s:?} is not a 32-bit number (0x..., #x... or decimal)"))
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Esi(a) => run_esi(&a),
        Command::Scan(a) => run_scan(&a),
    }
}

fn run_esi(a: &EsiArgs) -> anyhow::Result<()> {
    let name = a.file.display().to_string();
    let bytes = std::fs::read(&a.file).with_context(|| format!("{name}: cannot read"))?;
    let file = esi::parse(&esi::decode_text(&bytes), &name)?;
    if a.device.is_none() && a.product.is_none() {
        println!(
            "{} (vendor 0x{:08x}): {} devices",
            file.vendor_name,
            file.vendor_id,
            file.devices.len()
        );
        print!("{}", esi::device_list(&file));
        return Ok(());
    }
    let dev = file.find(a.device.as_deref(), a.product)?;
    let source = a
        .file
        .file_name()
        .map_or_else(|| name.clone(), |f| f.to_string_lossy().into_owned());
    print!("{}", esi::drive_section(&file, dev, &source)?);
    Ok(())
}

#[cfg(feature = "ethercat")]
fn run_scan(a: &ScanArgs) -> anyhow::Result<()> {
    let found = hal::ethercat::master::scan(&a.interface)?;
    if found.is_empty() {
        anyhow::bail!(
            "no EtherCAT slave answered on {}: check the cable and the link (`ip link show {}`), and that no other master runs on it",
            a.interface,
            a.interface
        );
    }
    println!(
        "{:>3}  {:>6}  {:>10}  {:>10}  {:>10}  {:<15}  {:<8}  {:<3}  name",
        "pos", "station", "vendor", "product", "revision", "state", "mailbox", "DC"
    );
    for s in &found {
        let state = if s.al_status_code == 0 {
            s.state_name()
        } else {
            format!("{} 0x{:04x}", s.state_name(), s.al_status_code)
        };
        println!(
            "{:>3}  0x{:04x}  0x{:08x}  0x{:08x}  0x{:08x}  {:<15}  {:<8}  {:<3}  {}",
            s.position,
            s.station,
            s.identity.vendor_id,
            s.identity.product_code,
            s.revision,
            state,
            s.protocols(),
            if s.dc { "yes" } else { "no" },
            s.name
        );
    }
    println!("{} slaves on {}", found.len(), a.interface);
    if let Some(path) = &a.json {
        let list: Vec<serde_json::Value> = found
            .iter()
            .map(|s| {
                serde_json::json!({
                    "position": s.position,
                    "station": s.station,
                    "vendor_id": s.identity.vendor_id,
                    "product_code": s.identity.product_code,
                    "revision": s.revision,
                    "name": s.name,
                    "state": s.state_name(),
                    "al_status_code": s.al_status_code,
                    "mailbox": s.protocols(),
                    "dc": s.dc,
                })
            })
            .collect();
        let doc = serde_json::json!({ "interface": a.interface, "slaves": list });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}

#[cfg(not(feature = "ethercat"))]
fn run_scan(a: &ScanArgs) -> anyhow::Result<()> {
    anyhow::bail!(
        "vservo ethercat scan --interface {}: this launcher was built without SOEM; build it with `cargo build --release --features ethercat`",
        a.interface
    )
}
