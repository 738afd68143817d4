//! What the README and the `docs/` pages state must be so: the encoded sizes of the radio
//! frames, the tests the fault table names, the repository paths they point to.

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

/// Every file or folder of the repository that the README or a `docs/` page names in
/// backticks exists (a path into a top-level folder of the repository; placeholders such
/// as `DIR/…` or `runs/NAME` name no repository path and are not checked), so that a
/// moved or renamed file breaks this test and not a reader's search.
#[test]
fn every_repository_path_the_guides_name_exists() {
    let top: Vec<String> = std::fs::read_dir(root())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| !name.starts_with('.') && name != "target" && name != "runs")
        .collect();
    let mut guides = vec![root().join("README.md")];
    for entry in std::fs::read_dir(root().join("docs")).unwrap() {
        guides.push(entry.unwrap().path());
    }
    let mut checked = 0;
    for guide in &guides {
        let text = std::fs::read_to_string(guide).unwrap();
        for tick in text.split('`').skip(1).step_by(2) {
            let path = tick.trim_end_matches('/');
            let plain = path
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-./".contains(c));
            let first = path.split('/').next().unwrap_or_default();
            // A folder under results/ is where a script writes (results/figure4/ once the
            // full budget ran), not a promise that it exists.
            let output_folder = first == "results" && tick.ends_with('/');
            // An upper-case part without an extension is a placeholder (`results/NAME`).
            let placeholder = path.split('/').any(|part| {
                !part.contains('.') && part.chars().all(|c| c.is_ascii_uppercase() || c == '_')
            });
            if !plain
                || !path.contains('/')
                || !top.iter().any(|t| t == first)
                || output_folder
                || placeholder
            {
                continue;
            }
            assert!(
                root().join(path).exists(),
                "{} names `{tick}`, which is not in the repository",
                guide.display()
            );
            checked += 1;
        }
    }
    assert!(checked > 30, "{checked} paths checked");
}
