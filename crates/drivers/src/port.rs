//! One OS thread per port, bridged to async code.
//!
//! `serialport` is blocking and the async serial crates are thinly
//! maintained, so each port's driver lives on its own thread, which runs the
//! jobs sent to it one at a time. Async code (the rig, on tokio) awaits the
//! result without blocking its executor; a job that waits for a slow device
//! holds up only that device's thread.
//!
//! ```no_run
//! # async fn demo(board: drivers::scpi::TxBoard<drivers::transport::SerialTransport>)
//! #     -> Result<(), Box<dyn std::error::Error>> {
//! use drivers::port::PortWorker;
//! let tx = PortWorker::spawn("tx", board)?;
//! let amps = tx.call(|b| b.current_a()).await??;
//! # let _ = amps; Ok(()) }
//! ```

use std::sync::Arc;
use std::sync::mpsc;
use std::thread::JoinHandle;

use tokio::sync::oneshot;

type Job<D> = Box<dyn FnOnce(&mut D) + Send>;

/// Why a job could not run.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error("port {port}: cannot start its worker thread")]
    Spawn {
        port: String,
        #[source]
        source: std::io::Error,
    },

    /// The worker is gone: it was shut down, or a job panicked (a bug; the
    /// driver's state is not trusted after that, so the port is closed).
    #[error("port {port}: its worker thread has stopped")]
    Gone { port: String },
}

/// A cloneable handle that submits jobs to a port's worker.
pub struct PortHandle<D> {
    name: Arc<str>,
    jobs: mpsc::Sender<Job<D>>,
}

impl<D> Clone for PortHandle<D> {
    fn clone(&self) -> Self {
        PortHandle {
            name: self.name.clone(),
            jobs: self.jobs.clone(),
        }
    }
}

impl<D> std::fmt::Debug for PortHandle<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PortHandle")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl<D: Send + 'static> PortHandle<D> {
    /// The port's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Runs `f` on the worker thread with the driver and awaits its result.
    pub async fn call<R, F>(&self, f: F) -> Result<R, PortError>
    where
        F: FnOnce(&mut D) -> R + Send + 'static,
        R: Send + 'static,
    {
        self.submit(f)?.await.map_err(|_| self.gone())
    }

    /// Like [`call`](Self::call), for code that is not async. Must not be
    /// called from inside an async task.
    pub fn call_blocking<R, F>(&self, f: F) -> Result<R, PortError>
    where
        F: FnOnce(&mut D) -> R + Send + 'static,
        R: Send + 'static,
    {
        self.submit(f)?.blocking_recv().map_err(|_| self.gone())
    }

    fn submit<R, F>(&self, f: F) -> Result<oneshot::Receiver<R>, PortError>
    where
        F: FnOnce(&mut D) -> R + Send + 'static,
        R: Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let job: Job<D> = Box::new(move |d: &mut D| {
            // The caller may have given up waiting; the job ran anyway.
            let _ = tx.send(f(d));
        });
        self.jobs.send(job).map_err(|_| self.gone())?;
        Ok(rx)
    }

    fn gone(&self) -> PortError {
        PortError::Gone {
            port: self.name.to_string(),
        }
    }
}

/// Owns a port's worker thread and, through it, the driver.
pub struct PortWorker<D> {
    handle: PortHandle<D>,
    thread: JoinHandle<D>,
}

impl<D> std::fmt::Debug for PortWorker<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PortWorker")
            .field("handle", &self.handle)
            .finish_non_exhaustive()
    }
}

impl<D: Send + 'static> PortWorker<D> {
    /// Moves `driver` onto a new thread named after the port.
    pub fn spawn(name: impl Into<String>, mut driver: D) -> Result<Self, PortError> {
        let name: String = name.into();
        let (tx, rx) = mpsc::channel::<Job<D>>();
        let thread = std::thread::Builder::new()
            .name(format!("port-{name}"))
            .spawn(move || {
                // Ends when every handle is dropped.
                while let Ok(job) = rx.recv() {
                    job(&mut driver);
                }
                driver
            })
            .map_err(|source| PortError::Spawn {
                port: name.clone(),
                source,
            })?;
        Ok(PortWorker {
            handle: PortHandle {
                name: name.into(),
                jobs: tx,
            },
            thread,
        })
    }

    /// A handle for other tasks. The worker lives while any handle does.
    pub fn handle(&self) -> PortHandle<D> {
        self.handle.clone()
    }

    /// See [`PortHandle::call`].
    pub async fn call<R, F>(&self, f: F) -> Result<R, PortError>
    where
        F: FnOnce(&mut D) -> R + Send + 'static,
        R: Send + 'static,
    {
        self.handle.call(f).await
    }

    /// See [`PortHandle::call_blocking`].
    pub fn call_blocking<R, F>(&self, f: F) -> Result<R, PortError>
    where
        F: FnOnce(&mut D) -> R + Send + 'static,
        R: Send + 'static,
    {
        self.handle.call_blocking(f)
    }

    /// Stops the worker once its queued jobs are done and returns the
    /// driver. Waits for other handles to be dropped too; blocking.
    pub fn shutdown(self) -> Result<D, PortError> {
        let PortWorker { handle, thread } = self;
        let port = handle.name().to_owned();
        drop(handle);
        thread.join().map_err(|_| PortError::Gone { port })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default)]
    struct Counter(u32);

    #[tokio::test]
    async fn jobs_run_in_order_on_the_worker() {
        let w = PortWorker::spawn("counter", Counter::default()).unwrap();
        let h = w.handle();
        let main_thread = std::thread::current().id();
        let (a, b) = tokio::join!(
            w.call(|c| {
                c.0 += 1;
                c.0
            }),
            h.call(move |c| {
                assert_ne!(std::thread::current().id(), main_thread);
                c.0 += 10;
                c.0
            })
        );
        assert_eq!(a.unwrap() + b.unwrap(), 1 + 11);
        drop(h);
        let c = tokio::task::spawn_blocking(move || w.shutdown())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(c.0, 11);
    }

    #[test]
    fn a_panicking_job_closes_the_port() {
        let w = PortWorker::spawn("fragile", Counter::default()).unwrap();
        let r = w.call_blocking(|_c| -> u32 { panic!("driver bug") });
        assert!(matches!(r, Err(PortError::Gone { .. })));
        let r = w.call_blocking(|c| c.0);
        assert!(matches!(r, Err(PortError::Gone { port }) if port == "fragile"));
        assert!(w.shutdown().is_err());
    }
}
