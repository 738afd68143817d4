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

/// Every test the README's fault table names exists in the file it names (a row whose
/// test was renamed or removed fails here, not in a reader's hands).
#[test]
fn every_test_the_fault_table_names_exists() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let table: Vec<&str> = readme
        .lines()
        .skip_while(|l| !l.starts_with("| fault | what is named"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert!(table.len() > 10, "the fault table: {table:?}");
    let mut checked = 0;
    for row in table {
        let cell = row.trim_end_matches('|').rsplit('|').next().unwrap();
        // "`file.rs`: `test_a`, `test_b`; `other.rs`: `test_c`" (notes in parentheses).
        let mut file: Option<String> = None;
        for tick in cell.split('`').skip(1).step_by(2) {
            if tick.ends_with(".rs") {
                file = Some(tick.to_string());
                continue;
            }
            let file = file
                .as_ref()
                .unwrap_or_else(|| panic!("no file before {tick}: {row}"));
            let path = if file.contains('/') {
                root().join(file)
            } else {
                root().join("tests/tests").join(file)
            };
            let source = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e} (row: {row})", path.display()));
            let name = tick.trim_end_matches('*');
            let wanted = if tick.ends_with('*') {
                format!("fn {name}")
            } else {
                format!("fn {name}(")
            };
            assert!(source.contains(&wanted), "{file} has no {wanted}: {row}");
            checked += 1;
        }
    }
    assert!(checked > 20, "{checked} tests named");
}
