fn main() -> std::process::ExitCode {
    leuko::cli::main()
}
