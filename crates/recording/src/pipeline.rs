//! Chunk compression off the caller's thread: a small pool of workers, each compressing whole
//! chunks with its own single-threaded codec, so a chunk's bytes never depend on the number of
//! workers. The writer submits chunks in sequence and writes the results back in that sequence.

use std::collections::BTreeMap;
use std::io;
use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crate::codec::{ChunkCompressor, Compression};

/// A sealed chunk to compress.
pub(crate) struct Job {
    pub seq: u64,
    /// Uncompressed records.
    pub records: Vec<u8>,
    /// Spare buffer for the compressed bytes.
    pub packed: Vec<u8>,
}

/// A compressed chunk, buffers handed back for reuse.
pub(crate) struct Done {
    pub seq: u64,
    pub records: Vec<u8>,
    /// Compressed records (unused for [`Compression::None`]).
    pub packed: Vec<u8>,
    /// CRC32 of `records`.
    pub crc: u32,
    pub result: io::Result<()>,
}

fn run(job: Job, codec: &mut Option<ChunkCompressor>) -> Done {
    let Job {
        seq,
        records,
        mut packed,
    } = job;
    let crc = crc32fast::hash(&records);
    let result = match codec {
        Some(c) => {
            match std::panic::catch_unwind(AssertUnwindSafe(|| c.compress(&records, &mut packed))) {
                Ok(r) => r,
                Err(_) => Err(io::Error::other("the chunk compressor panicked")),
            }
        }
        None => Ok(()),
    };
    Done {
        seq,
        records,
        packed,
        crc,
        result,
    }
}

/// Compresses chunks inline or on worker threads.
pub(crate) struct Compressors {
    /// Codec of the calling thread, used when there are no workers.
    inline: Option<ChunkCompressor>,
    jobs: Option<Sender<Job>>,
    results: Option<Receiver<Done>>,
    workers: Vec<JoinHandle<()>>,
    /// Results that arrived before the one being waited for.
    ready: BTreeMap<u64, Done>,
}

impl Compressors {
    /// `threads` workers for zstd or lz4 (0: compress on the calling thread); none for
    /// uncompressed chunks, whose only work is the CRC.
    pub(crate) fn new(kind: Compression, zstd_level: i32, threads: u32) -> io::Result<Self> {
        let make = || -> io::Result<Option<ChunkCompressor>> {
            match kind {
                Compression::None => Ok(None),
                _ => ChunkCompressor::new(kind, zstd_level).map(Some),
            }
        };
        let mut me = Self {
            inline: None,
            jobs: None,
            results: None,
            workers: Vec::new(),
            ready: BTreeMap::new(),
        };
        if threads == 0 || kind == Compression::None {
            me.inline = make()?;
            return Ok(me);
        }
        let (job_tx, job_rx) = channel::<Job>();
        let (done_tx, done_rx) = channel::<Done>();
        let job_rx = Arc::new(Mutex::new(job_rx));
        for i in 0..threads {
            let mut codec = make()?;
            let jobs = job_rx.clone();
            let done = done_tx.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("egovox-chunk-{i}"))
                .spawn(move || {
                    loop {
                        // The guard is dropped before compressing, so other workers can take jobs.
                        let next = match jobs.lock() {
                            Ok(rx) => rx.recv(),
                            Err(_) => return,
                        };
                        let Ok(job) = next else { return };
                        if done.send(run(job, &mut codec)).is_err() {
                            return;
                        }
                    }
                });
            match spawned {
                Ok(h) => me.workers.push(h),
                Err(e) if me.workers.is_empty() => {
                    tracing::warn!(error = %e, "cannot start chunk compression threads; compressing inline");
                    me.inline = make()?;
                    return Ok(me);
                }
                Err(e) => {
                    tracing::warn!(error = %e, started = me.workers.len(), "fewer chunk compression threads than asked");
                    break;
                }
            }
        }
        me.jobs = Some(job_tx);
        me.results = Some(done_rx);
        Ok(me)
    }

    /// Number of chunks that may be queued before the writer waits for the oldest.
    pub(crate) fn max_in_flight(&self) -> usize {
        self.workers.len()
    }

    /// Compresses `job` now (returning the result) or queues it for a worker (returning `None`).
    pub(crate) fn submit(&mut self, job: Job) -> Option<Done> {
        match &self.jobs {
            Some(tx) => match tx.send(job) {
                Ok(()) => None,
                Err(e) => {
                    let job = e.0;
                    Some(Done {
                        seq: job.seq,
                        records: job.records,
                        packed: job.packed,
                        crc: 0,
                        result: Err(io::Error::other("chunk compression threads stopped")),
                    })
                }
            },
            None => Some(run(job, &mut self.inline)),
        }
    }

    /// The result of chunk `seq`, waiting for it when `block`.
    pub(crate) fn take(&mut self, seq: u64, block: bool) -> Option<Done> {
        loop {
            if let Some(d) = self.ready.remove(&seq) {
                return Some(d);
            }
            let rx = self.results.as_ref()?;
            let next = if block {
                rx.recv().map_err(|_| ())
            } else {
                rx.try_recv().map_err(|_| ())
            };
            match next {
                Ok(d) if d.seq == seq => return Some(d),
                Ok(d) => {
                    self.ready.insert(d.seq, d);
                }
                Err(()) if block => {
                    return Some(Done {
                        seq,
                        records: Vec::new(),
                        packed: Vec::new(),
                        crc: 0,
                        result: Err(io::Error::other("chunk compression threads stopped")),
                    });
                }
                Err(()) => return None,
            }
        }
    }

    /// Stops the workers after their current jobs and waits for them.
    pub(crate) fn shutdown(&mut self) {
        self.jobs = None;
        for h in self.workers.drain(..) {
            let _ = h.join();
        }
        self.results = None;
        self.ready.clear();
    }
}

impl Drop for Compressors {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workers_return_every_chunk_and_match_inline_bytes() {
        let chunks: Vec<Vec<u8>> = (0..9u32)
            .map(|i| {
                (0..200_000u32)
                    .map(|j| ((j / 7) ^ i.wrapping_mul(31)) as u8)
                    .collect()
            })
            .collect();
        let mut inline = Compressors::new(Compression::Zstd, 3, 0).unwrap();
        let mut pool = Compressors::new(Compression::Zstd, 3, 3).unwrap();
        assert_eq!(pool.max_in_flight(), 3);
        for (i, c) in chunks.iter().enumerate() {
            let job = || Job {
                seq: i as u64,
                records: c.clone(),
                packed: Vec::new(),
            };
            assert!(pool.submit(job()).is_none());
            let a = inline.submit(job()).unwrap();
            let b = pool.take(i as u64, true).unwrap();
            assert_eq!(
                (a.seq, a.crc, &a.packed),
                (b.seq, b.crc, &b.packed),
                "chunk {i}"
            );
            b.result.unwrap();
        }
        // Out-of-order arrival is reordered by sequence.
        for i in 100..106u64 {
            pool.submit(Job {
                seq: i,
                records: chunks[0].clone(),
                packed: Vec::new(),
            });
        }
        for i in (100..106u64).rev() {
            assert_eq!(pool.take(i, true).unwrap().seq, i);
        }
        assert!(pool.take(999, false).is_none());
        pool.shutdown();
    }
}
