//! `viwo topics`: the services in the namespace, with their topic and type.

use std::io::Write;

use anyhow::Result;

/// `viwo topics`.
pub fn run(ns: &str) -> Result<()> {
    let services = viwo_bus::list_services(ns)?;
    let mut out = std::io::stdout().lock();
    if services.is_empty() {
        writeln!(
            out,
            "no topics in namespace '{ns}' (is viwod running? it uses $VIWO_NAMESPACE too)"
        )?;
        return Ok(());
    }
    writeln!(
        out,
        "{:<14} {:<26} {:<22} {:>5}",
        "TOPIC", "SERVICE", "TYPE", "NODES"
    )?;
    for s in services {
        let desc = s
            .topic
            .and_then(viwo_bus::topic_by_name)
            .map(|t| t.description)
            .unwrap_or("");
        writeln!(
            out,
            "{:<14} {:<26} {:<22} {:>5}  {}",
            s.topic.unwrap_or("?"),
            s.service,
            s.type_name,
            s.nodes,
            desc
        )?;
    }
    Ok(())
}
