fn main() {
    std::process::exit(offcomm_launcher::main());
}
