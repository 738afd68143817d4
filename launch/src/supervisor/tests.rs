use super::*;

#[test]
fn the_default_run_folder_names_the_config_and_the_time() {
    let out = default_out(Path::new("launch/configs/default.toml"));
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let stamp = name
        .strip_prefix("default-")
        .expect("the config's stem first");
    // YYYYMMDD-HHMMSS, this year.
    assert_eq!(stamp.len(), 15, "{name}");
    assert_eq!(&stamp[8..9], "-");
    assert!(stamp[..4].parse::<i32>().unwrap() >= 2026, "{name}");
    assert_eq!(out.parent().unwrap().file_name().unwrap(), "runs");
}

#[test]
fn a_held_folder_is_refused_naming_the_holder() {
    let dir = std::env::temp_dir().join(format!("pdc-lock-{}", std::process::id()));
    let _held = lock_folder(&dir).ok().unwrap();
    let Err(Exit(kind, message)) = lock_folder(&dir) else {
        panic!("a second lock succeeded")
    };
    assert_eq!(kind.code(), 2);
    assert!(
        message.contains(&format!("in use by pid {}", std::process::id())),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
