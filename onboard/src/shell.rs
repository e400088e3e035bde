//! Thin IO shells (tokio): MAVLink transport, MQTT client, journal file, flight log file.

/// Normalises a connection string to the `mavlink` crate's form (`tcp:` means `tcpout:`),
/// or says why it is not one.
pub fn mavlink_address(url: &str) -> Result<String, String> {
    let (scheme, rest) = url
        .split_once(':')
        .ok_or_else(|| format!("`{url}` has no scheme (udpin:, udpout:, tcp:, tcpin:, serial:)"))?;
    let scheme = match scheme {
        "tcp" | "tcpout" => "tcpout",
        "tcpin" | "udpin" | "udpout" | "udpbcast" | "serial" => scheme,
        other => {
            return Err(format!(
                "unknown scheme `{other}:` (udpin:, udpout:, tcp:, tcpin:, serial:)"
            ));
        }
    };
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| format!("`{url}` needs HOST:PORT (or DEVICE:BAUD)"))?;
    if host.is_empty() || port.parse::<u32>().is_err() {
        return Err(format!(
            "`{url}` needs HOST:PORT (or DEVICE:BAUD) with a numeric port"
        ));
    }
    Ok(format!("{scheme}:{rest}"))
}
