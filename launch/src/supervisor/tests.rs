use super::*;

#[test]
fn civil_dates() {
    assert_eq!(civil_from_days(0), (1970, 1, 1));
    assert_eq!(civil_from_days(20_801), (2026, 12, 14));
    assert_eq!(civil_from_days(11_016), (2000, 2, 29));
}

#[test]
fn a_held_folder_is_refused_naming_the_holder() {
    let dir = std::env::temp_dir().join(format!("pdc-lock-{}", std::process::id()));
    let _held = lock_folder(&dir).ok().unwrap();
    let Err(Exit(code, message)) = lock_folder(&dir) else {
        panic!("a second lock succeeded")
    };
    assert_eq!(code, 2);
    assert!(
        message.contains(&format!("in use by pid {}", std::process::id())),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
