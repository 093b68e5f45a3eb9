//! The host end of the controller link: one [`Client`] per controller, over a serial port
//! (`serialport`), a unix socket, or a QEMU process it boots (`mps2-an386`, UART0 on a unix
//! socket in a fresh temporary directory: nothing listens on the network), one request in
//! flight at a time (the controllers' UARTs hold one byte). Frames are the core's
//! (`sapo_core::wire::frame`, `sapo_core::wire::msg`). `sapo controller` is built on it; the QEMU tests
//! drive the image through it.
//!
//! Requests are typed by their endpoint ([`Endpoint`]): [`Transport::send`] takes an
//! `E::Request` and returns its `E::Reply` or a [`LinkError`], for a controller on a link
//! ([`Client`]) or in the same process (the sim's).

use sapo_core::controller::REPLY_FRAME_LEN;
use sapo_core::wire::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
use sapo_core::wire::msg::{
    Endpoint, InfoEndpoint, InfoReply, InfoRequest, Reply, Request, Status, REQUEST_MAX_SIZE,
};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

/// Why an exchange with the controller failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The request did not fit a frame.
    #[error("encoding the request: {0}")]
    Encode(sapo_core::wire::frame::FrameError),
    /// Writing to or reading from the link failed.
    #[error("{what} the controller: {source}")]
    Io {
        /// `writing to` or `reading from`.
        what: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The controller closed the link.
    #[error("the controller closed the link")]
    Closed,
    /// No reply within the timeout (seconds).
    #[error("no reply from the controller within {0:.1} s")]
    Timeout(f64),
    /// The controller could not decode the request frame.
    #[error("the controller could not decode the request frame")]
    BadFrame,
    /// The controller answered with another message than the endpoint's reply (a controller
    /// without a usable model answers every request with a plan reply `no model`).
    #[error("the controller answered {endpoint} with {}", match status {
        Some(s) => format!("status `{s}` in a {got} reply"),
        None => format!("a {got} reply"),
    })]
    WrongReply {
        /// The endpoint asked.
        endpoint: &'static str,
        /// The endpoint whose reply came.
        got: &'static str,
        /// That reply's status, if it has one.
        status: Option<Status>,
    },
    /// The controller answered a plan request with a refusal.
    #[error("the controller refused request {id}: {status} (detail {detail})")]
    Refused {
        /// The request.
        id: u32,
        /// The reply's status.
        status: Status,
        /// The reply's detail code.
        detail: u32,
    },
    /// A plan reply whose actuators and forces do not match, or name actuators the plant does
    /// not have.
    #[error("malformed plan reply")]
    MalformedReply,
    /// No controller image at the path given (bad input).
    #[error(
        "no controller image at {} (build it with `cargo build -p firmware --profile firmware --target thumbv7em-none-eabihf`, or give --image)",
        .0.display()
    )]
    NoImage(PathBuf),
    /// The serial port cannot be opened (bad input).
    #[error("serial port {port}: {reason}")]
    Port {
        /// The port.
        port: String,
        /// Why.
        reason: String,
    },
    /// Nothing accepts a connection on the socket.
    #[error("connecting to {}: {cause}", path.display())]
    Connect {
        /// The socket.
        path: PathBuf,
        /// The last connection error.
        cause: std::io::Error,
    },
    /// Booting QEMU failed: its folder, its log or the process could not be made.
    #[error("{what}: {cause}")]
    Boot {
        /// What failed (`creating DIR`, `starting qemu-system-arm`).
        what: String,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// QEMU exited before its UART could be reached.
    #[error("QEMU exited: {status}: {cause}")]
    QemuExited {
        /// Its exit status, if known.
        status: String,
        /// The connection error.
        cause: Box<LinkError>,
    },
}

impl LinkError {
    /// Whether the error is bad user input (exit code 2: no image, a port that cannot be
    /// opened) rather than a failure of the exchange.
    pub fn is_input(&self) -> bool {
        matches!(self, LinkError::NoImage(_) | LinkError::Port { .. })
    }
}

/// Something that answers requests: a controller over a link ([`Client`]) or in this process.
pub trait Transport {
    /// Sends one request and returns the reply that echoes its id.
    fn call(&mut self, req: &Request) -> Result<Reply, LinkError>;

    /// Sends `req` to endpoint `E` and returns its typed reply; any other reply is a
    /// [`LinkError::WrongReply`].
    fn send<E: Endpoint>(&mut self, req: &E::Request) -> Result<E::Reply, LinkError>
    where
        Self: Sized,
    {
        let reply = self.call(&E::request(req.clone()))?;
        E::reply(reply).map_err(|other| LinkError::WrongReply {
            endpoint: E::NAME,
            got: other.endpoint,
            status: other.status,
        })
    }
}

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
    fn boot(image: &Path, log: Option<&Path>) -> Result<(Qemu, PathBuf), LinkError> {
        if !image.is_file() {
            return Err(LinkError::NoImage(image.to_path_buf()));
        }
        let dir = std::env::temp_dir().join(format!(
            "sapo-qemu-{}-{}",
            std::process::id(),
            Instant::now().elapsed().as_nanos()
        ));
        let boot = |what: String| move |cause| LinkError::Boot { what, cause };
        std::fs::create_dir_all(&dir).map_err(boot(format!("creating {}", dir.display())))?;
        let sock = dir.join("uart0.sock");
        let stdout = match log {
            Some(p) => Stdio::from(
                std::fs::File::create(p).map_err(boot(format!("creating {}", p.display())))?,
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
            .map_err(boot("starting qemu-system-arm".into()))?;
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

fn connect_socket(
    path: &Path,
    wait: Duration,
) -> Result<std::os::unix::net::UnixStream, LinkError> {
    let t0 = Instant::now();
    loop {
        match std::os::unix::net::UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(cause) if t0.elapsed() > wait => {
                return Err(LinkError::Connect {
                    path: path.to_path_buf(),
                    cause,
                })
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// The link's poll interval as the socket's read timeout.
fn set_read_timeout(s: &std::os::unix::net::UnixStream) -> Result<(), LinkError> {
    s.set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(|source| LinkError::Io {
            what: "configuring the socket to",
            source,
        })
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
    pub fn port(port: &str, baud: u32, timeout: Duration) -> Result<Client, LinkError> {
        let p = serialport::new(port, baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| LinkError::Port {
                port: port.to_string(),
                reason: e.to_string(),
            })?;
        Ok(Client::new(Box::new(p), timeout, None))
    }

    /// A controller behind a unix socket (QEMU's `-serial unix:PATH,server=on`).
    pub fn socket(path: &Path, timeout: Duration) -> Result<Client, LinkError> {
        let s = connect_socket(path, Duration::from_secs(2))?;
        set_read_timeout(&s)?;
        Ok(Client::new(Box::new(s), timeout, None))
    }

    /// Boots `image` in QEMU (see the module docs) and connects to its UART0; QEMU is stopped
    /// when the client is dropped.
    pub fn qemu(image: &Path, log: Option<&Path>, timeout: Duration) -> Result<Client, LinkError> {
        let (mut q, sock) = Qemu::boot(image, log)?;
        let s = match connect_socket(&sock, Duration::from_secs(10)) {
            Ok(s) => s,
            Err(e) => {
                let status = q.child.try_wait().ok().flatten();
                return Err(LinkError::QemuExited {
                    status: format!("{status:?}"),
                    cause: Box::new(e),
                });
            }
        };
        set_read_timeout(&s)?;
        Ok(Client::new(Box::new(s), timeout, Some(q)))
    }

    /// A fresh request id.
    pub fn id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// Asks for the controller's [`InfoReply`].
    pub fn info(&mut self) -> Result<InfoReply, LinkError> {
        let id = self.id();
        self.send::<InfoEndpoint>(&InfoRequest { id })
    }
}

impl Transport for Client {
    /// Sends one request and waits for its reply (other frames are reported and skipped).
    fn call(&mut self, req: &Request) -> Result<Reply, LinkError> {
        let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
        let mut frame = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
        let n = encode_msg(req, &mut scratch, &mut frame).map_err(LinkError::Encode)?;
        self.stream
            .write_all(&frame[..n])
            .and_then(|_| self.stream.flush())
            .map_err(|source| LinkError::Io {
                what: "writing to",
                source,
            })?;
        let want = req.id();
        let t0 = Instant::now();
        let mut buf = [0u8; 256];
        loop {
            if t0.elapsed() > self.timeout {
                return Err(LinkError::Timeout(self.timeout.as_secs_f64()));
            }
            let got = match self.stream.read(&mut buf) {
                Ok(0) => return Err(LinkError::Closed),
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
                Err(source) => {
                    return Err(LinkError::Io {
                        what: "reading from",
                        source,
                    })
                }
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
                                return Err(LinkError::BadFrame)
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
}
