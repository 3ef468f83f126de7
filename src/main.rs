//! The `gr` command-line tool; see `gr --help` and [`gr::examples::cli`].

fn main() -> std::process::ExitCode {
    gr::examples::cli::main()
}
