//! The controller on a transport: [`SerialDevice`] (COBS frames on a byte stream:
//! a UART, USB CDC, a TCP socket) and [`CanDevice`] (segmented datagrams on a CAN
//! bus). Both are sans-IO: bytes or frames in with `now`, bytes or frames out from a
//! fixed transmit queue, setpoints from [`SerialDevice::poll`] / [`CanDevice::poll`].
//! A full transmit queue drops telemetry (counted in the status), never blocks the
//! control loop; a dropped reply is recovered by the host's retransmission.

use core::time::Duration;

use embedded_can::Frame;
use embedded_storage::nor_flash::NorFlash;
use heapless::Deque;

use crate::link::can::{reply_id, request_id, FrameFormat, Reassembler, Segmenter};
use crate::link::delivery::{Instant, MAX_REPLY};
use crate::link::serial::{encode_frame, FrameAccumulator, MAX_FRAME};
use crate::link::wire::{encode_datagram, Event, FromDevice, MAX_DATAGRAM};
use crate::method::reproduce::Setpoint;

use super::{ConfigError, Controller, DeviceConfig};

/// Bytes of the transmit queue of either port.
pub const TX_QUEUE: usize = 4096;
/// Bytes a [`SerialDevice`] adds to its controller (receive buffer, transmit queue).
pub const SERIAL_PORT_BYTES: usize = MAX_FRAME + TX_QUEUE + 64;
/// Bytes a [`CanDevice`] adds to its controller (reassembly, segmenter, queue).
pub const CAN_PORT_BYTES: usize = 2 * MAX_DATAGRAM + TX_QUEUE + 128;
/// A message in progress on the CAN bus is dropped after this silence.
pub const CAN_TIMEOUT: Duration = Duration::from_millis(100);

/// Largest event datagram.
const MAX_EVENT: usize = 128;

fn push_all<const Q: usize>(queue: &mut Deque<u8, Q>, bytes: &[u8]) -> bool {
    if Q.saturating_sub(queue.len()) < bytes.len() {
        return false;
    }
    for &b in bytes {
        let _ = queue.push_back(b);
    }
    true
}

/// The controller on a byte stream.
pub struct SerialDevice<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
{
    /// The controller.
    pub controller: Controller<F, B, N, M, S>,
    rx: FrameAccumulator<MAX_FRAME>,
    tx: Deque<u8, TX_QUEUE>,
}

const _: () = assert!(
    size_of::<SerialDevice<super::NoFlash, &'static mut [u8], 16, 2, 4>>()
        <= size_of::<Controller<super::NoFlash, &'static mut [u8], 16, 2, 4>>() + SERIAL_PORT_BYTES
);

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    SerialDevice<F, B, N, M, S>
{
    /// A controller on a byte stream.
    pub fn new(flash: F, buffer: B, config: DeviceConfig) -> Result<Self, ConfigError> {
        Ok(SerialDevice {
            controller: Controller::new(flash, buffer, config)?,
            rx: FrameAccumulator::new(),
            tx: Deque::new(),
        })
    }

    /// Takes received bytes; replies go to the transmit queue.
    pub fn receive(&mut self, now: Instant, bytes: &[u8]) {
        let mut reply = [0u8; MAX_REPLY];
        let mut frame = [0u8; crate::link::serial::max_frame_len(MAX_REPLY)];
        let (controller, tx) = (&mut self.controller, &mut self.tx);
        // A dropped frame is ignored: the host sends its request again.
        self.rx.feed_datagrams(bytes, |datagram| {
            let Some(n) = datagram
                .ok()
                .and_then(|d| controller.on_datagram(now, d, &mut reply))
            else {
                return;
            };
            if let Ok(m) = encode_frame(reply.get(..n).unwrap_or_default(), &mut frame) {
                let _ = push_all(tx, frame.get(..m).unwrap_or_default());
            }
        });
    }

    /// Runs the control loop at `now`; returns the arm's setpoint of this tick, if
    /// one was due. Call again while [`SerialDevice::poll_at`] is not after `now`.
    pub fn poll(&mut self, now: Instant) -> Option<Setpoint> {
        let out = self.controller.tick(now);
        for event in &out.events {
            if !self.queue_event(event) {
                self.controller.count_dropped_telemetry();
            }
        }
        out.setpoint
    }

    fn queue_event(&mut self, event: &Event) -> bool {
        let mut datagram = [0u8; MAX_EVENT];
        let mut frame = [0u8; crate::link::serial::max_frame_len(MAX_EVENT)];
        let Ok(n) = encode_datagram(&FromDevice::Event(event.clone()), &mut datagram) else {
            return false;
        };
        let Ok(m) = encode_frame(datagram.get(..n).unwrap_or_default(), &mut frame) else {
            return false;
        };
        push_all(&mut self.tx, frame.get(..m).unwrap_or_default())
    }

    /// When [`SerialDevice::poll`] is due next.
    pub fn poll_at(&self) -> Option<Instant> {
        self.controller.poll_at()
    }

    /// Moves queued bytes into `out`; returns how many.
    pub fn transmit(&mut self, out: &mut [u8]) -> usize {
        let mut n = 0;
        for slot in out.iter_mut() {
            match self.tx.pop_front() {
                Some(b) => {
                    *slot = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    /// Bytes waiting to be sent.
    pub fn pending(&self) -> usize {
        self.tx.len()
    }
}

/// The controller on a CAN bus, node `node` (1..=127).
pub struct CanDevice<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize> {
    /// The controller.
    pub controller: Controller<F, B, N, M, S>,
    rx: Reassembler<MAX_DATAGRAM>,
    segmenter: Segmenter,
    /// Datagrams to send, each as a u16 LE length and its bytes.
    queue: Deque<u8, TX_QUEUE>,
}

const _: () = assert!(
    size_of::<CanDevice<super::NoFlash, &'static mut [u8], 16, 2, 4>>()
        <= size_of::<Controller<super::NoFlash, &'static mut [u8], 16, 2, 4>>() + CAN_PORT_BYTES
);

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    CanDevice<F, B, N, M, S>
{
    /// A controller as node `node`, sending `format` frames.
    pub fn new(
        flash: F,
        buffer: B,
        config: DeviceConfig,
        node: u8,
        format: FrameFormat,
    ) -> Result<Self, ConfigError> {
        Ok(CanDevice {
            controller: Controller::new(flash, buffer, config)?,
            rx: Reassembler::new(request_id(node), CAN_TIMEOUT),
            segmenter: Segmenter::new(reply_id(node), format),
            queue: Deque::new(),
        })
    }

    fn queue_datagram(&mut self, datagram: &[u8]) -> bool {
        let Ok(len) = u16::try_from(datagram.len()) else {
            return false;
        };
        if TX_QUEUE.saturating_sub(self.queue.len()) < datagram.len() + 2 {
            return false;
        }
        push_all(&mut self.queue, &len.to_le_bytes()) && push_all(&mut self.queue, datagram)
    }

    /// Takes one received frame (frames for other nodes are ignored).
    pub fn receive_frame<Fr: Frame>(&mut self, now: Instant, frame: &Fr) {
        let mut reply = [0u8; MAX_REPLY];
        let n = match self.rx.push(now, frame) {
            Some(Ok(datagram)) => self.controller.on_datagram(now, datagram, &mut reply),
            _ => None,
        };
        if let Some(n) = n {
            let _ = self.queue_datagram(reply.get(..n).unwrap_or_default());
        }
    }

    /// Runs the control loop and the reassembly timeout at `now` (see
    /// [`SerialDevice::poll`]).
    pub fn poll(&mut self, now: Instant) -> Option<Setpoint> {
        let _ = self.rx.poll(now);
        let out = self.controller.tick(now);
        for event in &out.events {
            let mut datagram = [0u8; MAX_EVENT];
            let queued = encode_datagram(&FromDevice::Event(event.clone()), &mut datagram)
                .is_ok_and(|n| self.queue_datagram(datagram.get(..n).unwrap_or_default()));
            if !queued {
                self.controller.count_dropped_telemetry();
            }
        }
        out.setpoint
    }

    /// When [`CanDevice::poll`] is due next.
    pub fn poll_at(&self) -> Option<Instant> {
        self.controller.poll_at()
    }

    /// The next frame to send, if any.
    pub fn transmit_frame<Fr: Frame>(&mut self) -> Option<Fr> {
        loop {
            if let Some(frame) = self.segmenter.next_frame::<Fr>() {
                match frame {
                    Ok(f) => return Some(f),
                    Err(_) => continue,
                }
            }
            let (Some(lo), Some(hi)) = (self.queue.pop_front(), self.queue.pop_front()) else {
                return None;
            };
            let len = usize::from(u16::from_le_bytes([lo, hi]));
            let mut datagram = [0u8; MAX_DATAGRAM];
            for b in datagram.iter_mut().take(len) {
                *b = self.queue.pop_front().unwrap_or(0);
            }
            if self
                .segmenter
                .load(datagram.get(..len).unwrap_or_default())
                .is_err()
            {
                return None;
            }
        }
    }

    /// Whether frames are waiting.
    pub fn pending(&self) -> bool {
        !self.queue.is_empty() || !self.segmenter.is_idle()
    }
}
