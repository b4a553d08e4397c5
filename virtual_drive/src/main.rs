//! `virtual_drive --interface IF [...]`: three emulated EtherCAT CiA 402 drives on `IF`, test
//! equipment for `supervisor run --plant ethercat` without hardware ([`virtual_drive::cli`]).

fn main() -> std::process::ExitCode {
    virtual_drive::cli::main()
}
