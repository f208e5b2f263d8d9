//! Link addresses: the strings in `config/rovctl.toml` and on `--autopilot` / `--operator` / `--connect`.
//!
//! | form | meaning | typical use |
//! |---|---|---|
//! | `udpin:IP:PORT` | UDP server: bind IP:PORT, reply to the last sender | BlueOS router endpoint pointed at the Pi; `rovctl run --operator udpin:0.0.0.0:14600` |
//! | `udpout:HOST:PORT` | UDP client: send to HOST:PORT from an ephemeral port | BlueOS's `0.0.0.0:14550` server, `rovctl sim` |
//! | `tcpout:HOST:PORT` | TCP client | ArduSub SITL's SERIAL0 on 5760 |
//! | `serial:DEVICE:BAUD` | serial port, 8N1 | Pixhawk over USB, `serial:/dev/ttyACM0:115200` |
//!
//! The serial form splits at the *last* colon, so device paths that contain ':' (for example
//! `/dev/serial/by-id/usb-ArduPilot_Pixhawk1:if00`) work; they are handed to the crate's
//! `SerialConfig::new` rather than re-parsed. A `udpin` server cannot send until it has heard from its
//! peer (the crate drops such sends), so the autopilot side of a `udpin` link must talk first.

use std::fmt;
use std::net::{IpAddr, SocketAddr};
use std::str::FromStr;

use mavlink::{ConnectionAddress, SerialConfig, TcpConfig, TcpMode, UdpConfig, UdpMode};

use super::LinkError;

/// The forms accepted, for error messages.
pub const ACCEPTED_FORMS: &str =
    "udpin:IP:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, serial:DEVICE:BAUD (e.g. serial:/dev/ttyACM0:115200)";

/// Lowest and highest serial baud rate accepted (covers 1200 baud radios to 4 Mbaud USB bridges).
const BAUD_MIN: u32 = 1_200;
const BAUD_MAX: u32 = 4_000_000;

/// A validated MAVLink link address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkAddress {
    /// UDP server bound to this socket address.
    UdpIn(SocketAddr),
    /// UDP client sending to `host:port` (host may be a name, resolved when opened).
    UdpOut { host: String, port: u16 },
    /// TCP client connecting to `host:port`.
    TcpOut { host: String, port: u16 },
    /// Serial device at a baud rate.
    Serial { device: String, baud: u32 },
}

impl LinkAddress {
    /// Parse and validate an address string.
    pub fn parse(text: &str) -> Result<Self, LinkError> {
        let bad = |reason: &str| LinkError::Address {
            address: text.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = text
            .split_once(':')
            .ok_or_else(|| bad("missing the 'scheme:' prefix"))?;
        match scheme {
            "udpin" => {
                let (host, port) = host_port(rest).map_err(|r| bad(&r))?;
                let ip: IpAddr = host.parse().map_err(|_| {
                    bad("udpin needs an IP address to bind (e.g. 0.0.0.0), not a host name")
                })?;
                Ok(Self::UdpIn(SocketAddr::new(ip, port)))
            }
            "udpout" => {
                let (host, port) = host_port(rest).map_err(|r| bad(&r))?;
                Ok(Self::UdpOut { host, port })
            }
            "tcpout" => {
                let (host, port) = host_port(rest).map_err(|r| bad(&r))?;
                Ok(Self::TcpOut { host, port })
            }
            "serial" => {
                let (device, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| bad("serial needs DEVICE:BAUD"))?;
                if device.is_empty() {
                    return Err(bad("empty serial device path"));
                }
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| bad(&format!("baud '{baud}' is not a whole number")))?;
                if !(BAUD_MIN..=BAUD_MAX).contains(&baud) {
                    return Err(bad(&format!("baud {baud} outside {BAUD_MIN}..={BAUD_MAX}")));
                }
                Ok(Self::Serial {
                    device: device.to_string(),
                    baud,
                })
            }
            "tcpin" | "udpbcast" | "file" => Err(bad(&format!(
                "'{scheme}' is a mavlink crate form rovctl does not use"
            ))),
            _ => Err(bad(&format!("unknown scheme '{scheme}'"))),
        }
    }

    /// The crate's connection address for this link.
    pub fn to_connection_address(&self) -> ConnectionAddress {
        match self {
            Self::UdpIn(addr) => UdpConfig::new(addr.to_string(), UdpMode::Udpin).into(),
            Self::UdpOut { host, port } => {
                UdpConfig::new(join_host_port(host, *port), UdpMode::Udpout).into()
            }
            Self::TcpOut { host, port } => {
                TcpConfig::new(join_host_port(host, *port), TcpMode::TcpOut).into()
            }
            Self::Serial { device, baud } => SerialConfig::new(device.clone(), *baud).into(),
        }
    }
}

impl FromStr for LinkAddress {
    type Err = LinkError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for LinkAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(addr) => write!(f, "udpin:{addr}"),
            Self::UdpOut { host, port } => write!(f, "udpout:{}", join_host_port(host, *port)),
            Self::TcpOut { host, port } => write!(f, "tcpout:{}", join_host_port(host, *port)),
            Self::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

/// Split `HOST:PORT` (or `[v6]:PORT`) and check the port.
fn host_port(rest: &str) -> Result<(String, u16), String> {
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| "needs HOST:PORT".to_string())?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err("empty host".to_string());
    }
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port '{port}' is not a number in 1..=65535"))?;
    if port == 0 {
        return Err("port 0 is not a usable port".to_string());
    }
    Ok((host.to_string(), port))
}

fn join_host_port(host: &str, port: u16) -> String {
    if host.contains(':') {
        format!("[{host}]:{port}")
    } else {
        format!("{host}:{port}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepted_forms_parse() {
        assert_eq!(
            LinkAddress::parse("udpin:0.0.0.0:14550").unwrap(),
            LinkAddress::UdpIn("0.0.0.0:14550".parse().unwrap())
        );
        assert_eq!(
            LinkAddress::parse("udpout:192.168.2.2:14550").unwrap(),
            LinkAddress::UdpOut {
                host: "192.168.2.2".into(),
                port: 14550
            }
        );
        assert_eq!(
            LinkAddress::parse("tcpout:localhost:5760").unwrap(),
            LinkAddress::TcpOut {
                host: "localhost".into(),
                port: 5760
            }
        );
        assert_eq!(
            LinkAddress::parse("serial:/dev/ttyACM0:115200").unwrap(),
            LinkAddress::Serial {
                device: "/dev/ttyACM0".into(),
                baud: 115200
            }
        );
    }

    #[test]
    fn serial_path_with_colon_keeps_the_path() {
        let a = LinkAddress::parse("serial:/dev/serial/by-id/usb-ArduPilot:if00:921600").unwrap();
        assert_eq!(
            a,
            LinkAddress::Serial {
                device: "/dev/serial/by-id/usb-ArduPilot:if00".into(),
                baud: 921600
            }
        );
        assert_eq!(
            a.to_string(),
            "serial:/dev/serial/by-id/usb-ArduPilot:if00:921600"
        );
    }

    #[test]
    fn ipv6_round_trips() {
        let a = LinkAddress::parse("udpout:[::1]:14550").unwrap();
        assert_eq!(a.to_string(), "udpout:[::1]:14550");
        let b = LinkAddress::parse("udpin:[::]:14550").unwrap();
        assert_eq!(b.to_string(), "udpin:[::]:14550");
    }

    #[test]
    fn bad_addresses_name_the_address_and_the_forms() {
        for bad in [
            "14550",
            "udp:1.2.3.4:5",
            "udpin:myhost:14550",
            "udpout:1.2.3.4",
            "udpout:1.2.3.4:0",
            "tcpout::5760",
            "tcpout:h:99999",
            "serial:/dev/ttyACM0",
            "serial:/dev/ttyACM0:fast",
            "serial:/dev/ttyACM0:12",
            "serial::115200",
            "tcpin:0.0.0.0:5760",
        ] {
            let e = LinkAddress::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
            assert!(e.contains("accepted forms: udpin:IP:PORT"), "{e}");
        }
    }
}
