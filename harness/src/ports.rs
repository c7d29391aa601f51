//! `kneexo ports`: the serial ports of this machine, with USB vendor and product ids, so the
//! user can find the exo's Arduino Mega 2560 (USB id 2341:0042 or 2341:0010).

use serialport::SerialPortType;

/// Arduino's USB vendor id.
pub const ARDUINO_VID: u16 = 0x2341;
/// USB product ids of the Arduino Mega 2560 (R3 and earlier).
pub const MEGA_2560_PIDS: [u16; 2] = [0x0042, 0x0010];

/// One line per port.
pub fn list() -> Result<Vec<String>, serialport::Error> {
    let mut ports = serialport::available_ports()?;
    ports.sort_by(|a, b| a.port_name.cmp(&b.port_name));
    Ok(ports
        .into_iter()
        .map(|p| match p.port_type {
            SerialPortType::UsbPort(u) => {
                let mega = u.vid == ARDUINO_VID && MEGA_2560_PIDS.contains(&u.pid);
                format!(
                    "{}  usb {:04x}:{:04x}{}{}{}",
                    p.port_name,
                    u.vid,
                    u.pid,
                    u.manufacturer.map(|m| format!("  {m}")).unwrap_or_default(),
                    u.product.map(|m| format!("  {m}")).unwrap_or_default(),
                    if mega {
                        "  (Arduino Mega 2560: the exo's controller)"
                    } else {
                        ""
                    }
                )
            }
            SerialPortType::PciPort => format!("{}  pci", p.port_name),
            SerialPortType::BluetoothPort => format!("{}  bluetooth", p.port_name),
            SerialPortType::Unknown => format!("{}  unknown", p.port_name),
        })
        .collect())
}
