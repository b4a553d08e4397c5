//! `supervisor ethercat scan --interface IF [--config FILE] [--json]`: the bus read
//! (`ethercat::scan`), printed as a table or one JSON object. Exit 0 when a start
//! would get past the drives' set-up, 1 when it would be refused (why is printed), 2 bad input
//! (no such interface, a bad configuration).

use ethercat::identity::DriveId;
use ethercat::pdo::{AssignedPdo, Assignment};
use ethercat::scan::{self, BusScan, DeviceScan, sii_pdo_text};
use ethercat::sii::SiiPdo;
use serde_json::{Value, json};

use crate::cli::{ArgsEthercatScan, ethercat_config};
use crate::outcome::{CommandError, CommandResult, Outcome};

/// Runs the scan and prints it.
pub fn run(args: &ArgsEthercatScan) -> CommandResult {
    let cfg = ethercat_config(args.config.as_deref(), &args.interface)
        .map_err(CommandError::bad_input)?;
    let bus = scan::scan(&cfg).map_err(|e| {
        if e.is_bad_input() {
            CommandError::bad_input(e)
        } else {
            CommandError::failed(e)
        }
    })?;
    if args.json {
        println!("{}", to_json(&bus));
    } else {
        print!("{}", to_text(&bus));
    }
    Ok(Outcome::success_if(bus.would_start()))
}

fn hex32(v: u32) -> String {
    format!("{v:#010x}")
}

fn identity(id: &DriveId) -> Value {
    json!({
        "position": id.position,
        "name": id.name,
        "vendor_id": hex32(id.vendor_id),
        "product_code": hex32(id.product_code),
        "revision": hex32(id.revision),
        "serial": hex32(id.serial),
    })
}

fn pdo_json(p: &AssignedPdo) -> Value {
    json!({
        "index": format!("{:#06x}", p.index),
        "entries": p.entries.iter().map(|e| json!({
            "index": format!("{:#06x}", e.index), "sub": e.sub, "bits": e.bits,
        })).collect::<Vec<_>>(),
    })
}

fn sii_pdo_json(p: &SiiPdo) -> Value {
    json!({
        "index": format!("{:#06x}", p.index),
        "sync_manager": (p.sync_manager != 0xFF).then_some(p.sync_manager),
        "fixed": p.flags & 0x0010 != 0,
        "entries": p.entries.iter().map(|e| json!({
            "index": format!("{:#06x}", e.index), "sub": e.sub, "bits": e.bits,
        })).collect::<Vec<_>>(),
    })
}

fn assignment_json(a: &Assignment) -> Value {
    json!({
        "rx": a.rx.iter().map(pdo_json).collect::<Vec<_>>(),
        "tx": a.tx.iter().map(pdo_json).collect::<Vec<_>>(),
    })
}

fn device_json(d: &DeviceScan) -> Value {
    let mut v = identity(&d.id);
    v["state"] = json!(d.state);
    v["al_status"] = json!(d.al_status);
    match &d.sii {
        Ok(s) => {
            v["mailbox"] = json!(s.mailbox.names());
            v["coe"] = json!(s.coe.names());
            v["dc"] = json!({
                "esc": d.dc,
                "sii_op_modes": s.dc_modes.iter().map(|m| json!({
                    "name": m.name, "assign_activate": format!("{:#06x}", m.assign_activate),
                    "sync0": m.sync0(), "sync1": m.sync1(),
                })).collect::<Vec<_>>(),
            });
            v["sii_pdos"] = json!({
                "rx": s.rx_pdos.iter().map(sii_pdo_json).collect::<Vec<_>>(),
                "tx": s.tx_pdos.iter().map(sii_pdo_json).collect::<Vec<_>>(),
            });
        }
        Err(e) => {
            v["sii_error"] = json!(e);
            v["dc"] = json!({ "esc": d.dc });
        }
    }
    v["assignment"] = match &d.assignment {
        Some(Ok(a)) => assignment_json(a),
        Some(Err(e)) => json!({ "error": e }),
        None => Value::Null,
    };
    v["objects"] = json!(
        d.objects
            .iter()
            .map(|o| {
                let mut j = json!({
                    "index": format!("{:#06x}", o.index),
                    "name": o.name,
                });
                match &o.value {
                    Ok(Some(x)) => {
                        j["present"] = json!(true);
                        j["value"] = json!(x);
                    }
                    Ok(None) => j["present"] = json!(false),
                    Err(e) => j["error"] = json!(e),
                }
                j
            })
            .collect::<Vec<_>>()
    );
    v["axis"] = json!(d.axis);
    v["driver"] = json!(d.driver);
    v["refusal"] = json!(d.refusal);
    v
}

/// The scan as one JSON object.
pub fn to_json(bus: &BusScan) -> Value {
    json!({
        "interface": bus.interface,
        "devices": bus.devices.iter().map(device_json).collect::<Vec<_>>(),
        "missing_axes": bus.missing.iter().map(|(axis, position)| json!({
            "axis": axis, "position": position,
        })).collect::<Vec<_>>(),
        "timing": match &bus.timing {
            Ok(t) => json!({ "mode": t }),
            Err(e) => json!({ "error": e }),
        },
        "warnings": bus.warnings,
        "would_start": bus.would_start(),
    })
}

/// The scan as a table.
pub fn to_text(bus: &BusScan) -> String {
    let mut s = format!(
        "EtherCAT bus on {}: {} device(s)\n",
        bus.interface,
        bus.devices.len()
    );
    for d in &bus.devices {
        let id = &d.id;
        s += &format!(
            "\n=== position {}: {} ({}, AL status {}) ===\n",
            id.position,
            if id.name.is_empty() {
                "no name"
            } else {
                &id.name
            },
            d.state,
            d.al_status
        );
        s += &format!(
            "  identity    vendor {}  product {}  revision {}  serial {}\n",
            hex32(id.vendor_id),
            hex32(id.product_code),
            hex32(id.revision),
            hex32(id.serial)
        );
        match &d.sii {
            Ok(sii) => {
                let names = |v: Vec<&str>| {
                    if v.is_empty() {
                        "none".to_string()
                    } else {
                        v.join(", ")
                    }
                };
                s += &format!(
                    "  mailbox     {} (CoE: {})\n",
                    names(sii.mailbox.names()),
                    names(sii.coe.names())
                );
                let modes: Vec<String> = sii.dc_modes.iter().map(|m| m.describe()).collect();
                s += &format!(
                    "  DC          ESC {}; SII op modes {}\n",
                    d.dc,
                    if modes.is_empty() {
                        "none".to_string()
                    } else {
                        modes.join(", ")
                    }
                );
                for p in &sii.rx_pdos {
                    s += &format!("  SII RxPDO   {}\n", sii_pdo_text(p));
                }
                for p in &sii.tx_pdos {
                    s += &format!("  SII TxPDO   {}\n", sii_pdo_text(p));
                }
            }
            Err(e) => s += &format!("  SII         not readable: {e}\n"),
        }
        match &d.assignment {
            Some(Ok(a)) => s += &format!("  assigned    {a}\n"),
            Some(Err(e)) => s += &format!("  assigned    not readable: {e}\n"),
            None => s += "  assigned    (no CoE: not read)\n",
        }
        for o in &d.objects {
            let value = match &o.value {
                Ok(Some(v)) => format!("{v} ({})", hex32(*v)),
                Ok(None) => "absent".to_string(),
                Err(e) => format!("not readable: {e}"),
            };
            s += &format!("  {:#06x}      {:<34} {value}\n", o.index, o.name);
        }
        for (k, line) in d.driver.iter().enumerate() {
            let label = if k == 0 { "driver" } else { "" };
            s += &format!("  {label:<11} {line}\n");
        }
    }
    s += "\n";
    for (axis, position) in &bus.missing {
        s += &format!(
            "missing     axis {axis}: no device at position {position} \
             (hardware.ethercat.axes[{axis}].slave_position)\n"
        );
    }
    match &bus.timing {
        Ok(t) => s += &format!("timing      {t}\n"),
        Err(e) => s += &format!("timing      refused: {e}\n"),
    }
    for w in &bus.warnings {
        s += &format!("warning     {w}\n");
    }
    s += &format!(
        "a start     {}\n",
        if bus.would_start() {
            "would get past the drives' set-up (`supervisor run --plant ethercat`)".to_string()
        } else {
            let mut why: Vec<String> = bus
                .devices
                .iter()
                .filter_map(|d| d.refusal.as_ref().map(|r| format!("{}: {r}", d.id)))
                .collect();
            why.extend(
                bus.missing
                    .iter()
                    .map(|(a, p)| format!("axis {a}: no device at position {p}")),
            );
            if let Err(e) = &bus.timing {
                why.push(e.clone());
            }
            format!("would be refused: {}", why.join("; "))
        }
    );
    s
}
