//! The README states the encoded sizes of the radio frames: they must be the real ones.

use protocol::radio::{encode, ObservationFrame};
use tests::root;

fn stated_bytes(readme: &str, row: &str) -> usize {
    let line = readme
        .lines()
        .find(|l| l.starts_with(&format!("| {row} |")))
        .unwrap_or_else(|| panic!("README has no '| {row} |' row"));
    let cell = line
        .trim_end_matches('|')
        .rsplit('|')
        .next()
        .unwrap()
        .trim();
    cell.strip_suffix(" bytes")
        .unwrap_or_else(|| panic!("'{cell}' is not 'K bytes'"))
        .parse()
        .unwrap()
}

#[test]
fn readme_frame_sizes_are_the_encoded_sizes() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let mut buf = [0u8; 64];
    let obs = encode(
        &ObservationFrame {
            sender: 2,
            state: [1.0, -2.0, 0.5, 0.0],
        },
        &mut buf,
    )
    .unwrap()
    .len();
    assert_eq!(stated_bytes(&readme, "observation frame"), obs);
}
