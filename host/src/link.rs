//! The host end of the controller link: one [`Client`] per controller, over a serial port
//! (`serialport`), a unix socket, or a QEMU process it boots (`mps2-an386`, UART0 on a unix
//! socket in a fresh temporary directory: nothing listens on the network), one request in
//! flight at a time (the controllers' UARTs hold one byte). Frames are the core's
//! (`sapo_core::frame`, `sapo_core::msg`). `sapo controller` is built on it; the QEMU tests
//! drive the image through it.

use anyhow::Context;
use sapo_core::controller::REPLY_FRAME_LEN;
use sapo_core::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
use sapo_core::msg::{InfoReply, Reply, Request, Status, REQUEST_MAX_SIZE};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

/// A byte stream to the controller.
trait Stream: Read + Write + Send {}
impl<T: Read + Write + Send> Stream for T {}

/// A QEMU process serving the image's UART0 on a unix socket; stopped on drop.
#[derive(Debug)]
struct Qemu {
    child: Child,
    dir: PathBuf,
}

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The image built with `--profile firmware` for the thumb target, in the workspace's `target/`.
pub fn default_image() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    root.join("target/thumbv7em-none-eabihf/firmware/mps2_an386")
}

impl Qemu {
    /// Boots `image` in its `uart` mode with UART0 on a socket in a fresh temporary directory.
    fn boot(image: &Path, log: Option<&Path>) -> anyhow::Result<(Qemu, PathBuf)> {
        if !image.is_file() {
            return Err(crate::Error::Input(format!(
                "no controller image at {} (build it with `cargo build -p firmware --profile firmware --target thumbv7em-none-eabihf`, or give --image)",
                image.display()
            ))
            .into());
        }
        let dir = std::env::temp_dir().join(format!(
            "sapo-qemu-{}-{}",
            std::process::id(),
            Instant::now().elapsed().as_nanos()
        ));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let sock = dir.join("uart0.sock");
        let stdout = match log {
            Some(p) => Stdio::from(
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
            ),
            None => Stdio::null(),
        };
        let child = Process::new("qemu-system-arm")
            .args(["-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic"])
            .args(["-monitor", "none", "-icount", "shift=0"])
            .args([
                "-semihosting-config",
                "enable=on,target=native,arg=firmware,arg=uart",
            ])
            .arg("-serial")
            .arg(format!("unix:{},server=on,wait=off", sock.display()))
            .arg("-kernel")
            .arg(image)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting qemu-system-arm")?;
        Ok((Qemu { child, dir }, sock))
    }
}

/// One controller on one link.
pub struct Client {
    stream: Box<dyn Stream>,
    acc: Box<FrameAccumulator<REPLY_FRAME_LEN>>,
    timeout: Duration,
    next_id: u32,
    _qemu: Option<Qemu>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("timeout", &self.timeout)
            .field("qemu", &self._qemu.is_some())
            .finish()
    }
}

fn connect_socket(path: &Path, wait: Duration) -> anyhow::Result<std::os::unix::net::UnixStream> {
    let t0 = Instant::now();
    loop {
        match std::os::unix::net::UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(e) if t0.elapsed() > wait => {
                return Err(anyhow::anyhow!("connecting to {}: {e}", path.display()))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

impl Client {
    fn new(stream: Box<dyn Stream>, timeout: Duration, qemu: Option<Qemu>) -> Client {
        Client {
            stream,
            acc: Box::default(),
            timeout,
            next_id: 1,
            _qemu: qemu,
        }
    }

    /// A controller on a serial port.
    pub fn port(port: &str, baud: u32, timeout: Duration) -> anyhow::Result<Client> {
        let p = serialport::new(port, baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| crate::Error::Input(format!("serial port {port}: {e}")))?;
        Ok(Client::new(Box::new(p), timeout, None))
    }

    /// A controller behind a unix socket (QEMU's `-serial unix:PATH,server=on`).
    pub fn socket(path: &Path, timeout: Duration) -> anyhow::Result<Client> {
        let s = connect_socket(path, Duration::from_secs(2))?;
        s.set_read_timeout(Some(Duration::from_millis(50)))?;
        Ok(Client::new(Box::new(s), timeout, None))
    }

    /// Boots `image` in QEMU (see the module docs) and connects to its UART0; QEMU is stopped
    /// when the client is dropped.
    pub fn qemu(image: &Path, log: Option<&Path>, timeout: Duration) -> anyhow::Result<Client> {
        let (mut q, sock) = Qemu::boot(image, log)?;
        let s = match connect_socket(&sock, Duration::from_secs(10)) {
            Ok(s) => s,
            Err(e) => {
                let status = q.child.try_wait().ok().flatten();
                return Err(e.context(format!("QEMU exited: {status:?}")));
            }
        };
        s.set_read_timeout(Some(Duration::from_millis(50)))?;
        Ok(Client::new(Box::new(s), timeout, Some(q)))
    }

    /// A fresh request id.
    pub fn id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// Sends one request and waits for its reply (other frames are reported and skipped).
    pub fn call(&mut self, req: &Request) -> anyhow::Result<Reply> {
        let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
        let mut frame = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
        let n = encode_msg(req, &mut scratch, &mut frame).map_err(|e| anyhow::anyhow!("{e}"))?;
        self.stream
            .write_all(&frame[..n])
            .and_then(|_| self.stream.flush())
            .context("writing to the controller")?;
        let want = req.id();
        let t0 = Instant::now();
        let mut buf = [0u8; 256];
        loop {
            if t0.elapsed() > self.timeout {
                anyhow::bail!(
                    "no reply from the controller within {:.1} s",
                    self.timeout.as_secs_f64()
                );
            }
            let got = match self.stream.read(&mut buf) {
                Ok(0) => anyhow::bail!("the controller closed the link"),
                Ok(k) => k,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    continue
                }
                Err(e) => return Err(anyhow::Error::new(e).context("reading from the controller")),
            };
            let mut rest = &buf[..got];
            let mut reply = None;
            while !rest.is_empty() {
                match self.acc.feed(rest) {
                    Feed::Pending => break,
                    Feed::Oversize { consumed } => {
                        rest = &rest[consumed..];
                        eprintln!("warning: an oversize frame from the controller was dropped");
                    }
                    Feed::Frame { consumed, frame } => {
                        let r = decode_msg::<Reply>(frame);
                        rest = &rest[consumed..];
                        match r {
                            Ok(r) if r.id() == want => reply = Some(r),
                            Ok(Reply::Plan(p)) if p.status == Status::BadFrame => {
                                anyhow::bail!("the controller could not decode the request frame")
                            }
                            Ok(r) => eprintln!("warning: a reply to request {} ignored", r.id()),
                            Err(e) => eprintln!("warning: a reply frame did not decode ({e})"),
                        }
                    }
                }
            }
            if let Some(r) = reply {
                return Ok(r);
            }
        }
    }

    /// Asks for the controller's [`InfoReply`].
    pub fn info(&mut self) -> anyhow::Result<InfoReply> {
        let id = self.id();
        match self.call(&Request::Info { id })? {
            Reply::Info(i) => Ok(i),
            Reply::Plan(p) => Err(anyhow::anyhow!(
                "the controller answered info with status `{}` (no usable model)",
                p.status
            )),
            Reply::Measure(_) => Err(anyhow::anyhow!(
                "the controller answered info with a measure reply"
            )),
        }
    }
}
