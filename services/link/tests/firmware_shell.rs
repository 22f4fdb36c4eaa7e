//! Runs the self-check of the porting guide's firmware shell (`examples/firmware_shell.rs`),
//! so that the shell the guide points to keeps working, not only compiling.

#[allow(dead_code)]
#[path = "../examples/firmware_shell.rs"]
mod firmware_shell;

#[test]
fn the_firmware_shell_passes_its_self_check() {
    if let Err(error) = firmware_shell::self_check() {
        panic!("firmware_shell self-check: {error}");
    }
}
