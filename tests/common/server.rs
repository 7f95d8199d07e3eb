//! A server process under test (`ara3c serve`, `ara3c rig twin`, a Python example server):
//! started, its first line `listening on HOST:PORT ...` read for the address, killed when
//! dropped (also when a test panics: no stray servers holding ports).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Output, Stdio};

pub struct Server {
    child: Option<Child>,
    /// `HOST:PORT` from the `listening on` line.
    pub addr: String,
}

impl Server {
    /// Starts `cmd` (its stdout is taken for the first line; stderr is left as the caller set
    /// it) and waits for `listening on HOST:PORT`.
    pub fn start(cmd: &mut Command) -> Server {
        let mut child = cmd
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the server");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .strip_prefix("listening on ")
            .and_then(|rest| rest.split_whitespace().next())
            .filter(|a| {
                a.rsplit(':')
                    .next()
                    .is_some_and(|p| p.parse::<u16>().is_ok())
            })
            .map(String::from);
        let Some(addr) = addr else {
            child.kill().ok();
            child.wait().ok();
            panic!("no `listening on HOST:PORT` in {line:?}");
        };
        Server {
            child: Some(child),
            addr,
        }
    }

    /// `ara3c ARGS` as a server.
    pub fn ara3c(args: &[&str]) -> Server {
        Self::start(Command::new(env!("CARGO_BIN_EXE_ara3c")).args(args))
    }

    /// `ara3c rig twin --lockstep --env ENV FLAGS` listening on `port` of 127.0.0.1 (0 = any).
    pub fn lockstep_twin(env: &str, port: u16, flags: &[&str]) -> Server {
        Self::start(
            Command::new(env!("CARGO_BIN_EXE_ara3c"))
                .args(["rig", "twin", "--lockstep", "--env", env, "--listen"])
                .arg(format!("127.0.0.1:{port}"))
                .args(flags)
                .stderr(Stdio::inherit()),
        )
    }

    pub fn port(&self) -> u16 {
        self.addr.rsplit(':').next().unwrap().parse().unwrap()
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| c.try_wait().unwrap().is_none())
    }

    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().ok();
            c.wait().ok();
        }
    }

    /// Kills it and returns what it wrote (the stderr the caller piped).
    pub fn kill_with_output(mut self) -> Output {
        let mut c = self.child.take().unwrap();
        c.kill().ok();
        c.wait_with_output().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}
