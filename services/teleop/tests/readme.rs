//! The README is the front door: it must show the two set-up commands and document every key
//! expression of the bus (non-Rust clients rely on that table).

use teleop_bus::keys;

fn readme() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md");
    std::fs::read_to_string(path).expect("README.md at the repository root")
}

#[test]
fn readme_shows_the_two_setup_commands() {
    let text = readme();
    assert!(text.contains("cargo run --release -p teleop -- demo"));
    assert!(text.contains("cargo test --workspace"));
}

#[test]
fn readme_documents_every_key_with_its_type() {
    let text = readme();
    for (key, type_name, qos) in keys::catalogue() {
        let documented = key
            .replace("teleop/leader/monitor", "teleop/<site>/monitor")
            .replace("teleop/follower/monitor", "teleop/<site>/monitor");
        let documented = documented
            .replace("teleop/leader/<service>", "teleop/<site>/<service>")
            .replace("teleop/follower/<service>", "teleop/<site>/<service>");
        let short_type = type_name.trim_start_matches("teleop.v1.");
        let row = text
            .lines()
            .find(|l| l.starts_with(&format!("| `{documented}` |")))
            .unwrap_or_else(|| panic!("README has no row for {documented}"));
        assert!(row.contains(&format!("`{short_type}`")), "row of {documented} names {short_type}: {row}");
        assert!(
            row.contains(&format!("| {} |", qos.as_str())),
            "row of {documented} gives QoS {}: {row}",
            qos.as_str()
        );
    }
}
