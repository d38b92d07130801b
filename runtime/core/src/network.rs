//! A network: a chain of dense layers bound to tensors of the weight file,
//! and its forward pass through two ping-pong scratch buffers. Binding
//! checks every tensor (shape against the configuration, dtype, finite
//! values); the forward pass never allocates and its work depends only on
//! the shapes.

use crate::capacity::{MAX_INT8_INPUT, MAX_LAYERS, MAX_WIDTH};
use crate::error::{check_len, LoadError, Shape, StageError, TensorName};
use crate::kernels::{self, Arena, Kernels, MatRef, Packed, Weights};
use crate::weight_file::layout::{Activation, Dtype, NetworkId};
use crate::weight_file::{TensorRef, WeightFile};
use half::f16;

/// One bound dense layer.
#[derive(Clone, Copy, Debug)]
pub struct DenseLayer<'w> {
    /// Weights `[out, in]`.
    pub weights: Weights<'w>,
    /// Bias `[out]`.
    pub bias: &'w [f32],
    /// Activation after the layer.
    pub activation: Activation,
    /// The weights repacked at load for the kernel path
    /// ([`Network::pack`]), if that path has a packed layout for them.
    pub packed: Option<Packed<'w>>,
}

impl DenseLayer<'_> {
    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.weights.shape().0
    }
    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.weights.shape().1
    }
}

/// Scratch buffers of a forward pass.
#[derive(Clone)]
pub struct Scratch {
    bufs: [[f32; MAX_WIDTH]; 2],
    /// Non-finite values seen in layer outputs (before activation) since
    /// the last [`Scratch::take_nonfinite`].
    pub nonfinite: u32,
    /// Quantized input of an int8 layer.
    pub xq: [i16; MAX_INT8_INPUT],
    /// The codes of `xq` split for a packed int8 layer
    /// ([`crate::kernels::packed::split_codes`]): high then low words.
    pub words: [u32; MAX_INT8_INPUT / 2],
}

impl Scratch {
    /// Zeroed scratch.
    pub const fn new() -> Self {
        Self {
            bufs: [[0.0; MAX_WIDTH]; 2],
            nonfinite: 0,
            xq: [0; MAX_INT8_INPUT],
            words: [0; MAX_INT8_INPUT / 2],
        }
    }

    /// Returns and clears the non-finite count.
    pub fn take_nonfinite(&mut self) -> u32 {
        core::mem::take(&mut self.nonfinite)
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new()
    }
}

/// A bound network.
#[derive(Clone, Debug)]
pub struct Network<'w> {
    /// Which network.
    pub id: NetworkId,
    /// Its layers, first to last.
    pub layers: heapless::Vec<DenseLayer<'w>, MAX_LAYERS>,
}

impl<'w> Network<'w> {
    /// Binds the tensors of network `id` as the configuration declares.
    pub fn bind(file: &WeightFile<'w>, id: NetworkId) -> Result<Self, LoadError> {
        let cfg = &file.config;
        let mut layers = heapless::Vec::new();
        for (i, decl) in cfg.network(id).layers.iter().enumerate() {
            let rows = decl.out_dim;
            let cols = cfg.layer_input(id, i);
            let wname = TensorName::layer(id.name(), i, "weight");
            let bname = TensorName::layer(id.name(), i, "bias");
            let weights = bind_weights(file.tensor(&wname)?, rows, cols)?;
            let bias = bind_f32(file.tensor(&bname)?, Shape::vector(rows))?;
            let _ = layers.push(DenseLayer {
                weights,
                bias,
                activation: decl.activation,
                packed: None,
            });
        }
        Ok(Self { id, layers })
    }

    /// Arena bytes [`Self::pack`] takes for layers `from..` on `kernels`.
    pub fn packed_bytes(&self, kernels: Kernels, from: usize) -> usize {
        let path = kernels.path();
        self.layers
            .iter()
            .skip(from)
            .map(|l| Packed::bytes(path, &l.weights))
            .sum()
    }

    /// Repacks layers `from..` into `arena` for `kernels` (layers the path
    /// runs unpacked stay as they are). `Err(needed)`: the arena is too
    /// small.
    pub fn pack(
        &mut self,
        kernels: Kernels,
        arena: &mut Arena<'w>,
        from: usize,
    ) -> Result<(), usize> {
        for l in self.layers.iter_mut().skip(from) {
            l.packed = Packed::pack(kernels.path(), &l.weights, arena)?;
        }
        Ok(())
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.in_dim())
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim())
    }

    /// Runs layers `from..` on `x` and writes the result into `out`.
    pub fn forward_from(
        &self,
        from: usize,
        path: Kernels,
        x: &[f32],
        out: &mut [f32],
        s: &mut Scratch,
    ) -> Result<(), StageError> {
        check_len("network output", out.len(), self.out_dim())?;
        if from >= self.layers.len() {
            check_len("network input", x.len(), out.len())?;
            out.copy_from_slice(x);
            return Ok(());
        }
        let mut last = 0;
        for (i, l) in self.layers.iter().enumerate().skip(from) {
            let (a, b) = s.bufs.split_at_mut(1);
            let (src, dst) = if (i - from).is_multiple_of(2) {
                (&b[0], &mut a[0])
            } else {
                (&a[0], &mut b[0])
            };
            let input = if i == from { x } else { &src[..l.in_dim()] };
            let y = &mut dst[..l.out_dim()];
            s.nonfinite += kernels::dense_layer_act(
                path,
                &l.weights,
                l.packed.as_ref(),
                l.activation,
                input,
                l.bias,
                y,
                &mut s.xq,
                &mut s.words,
            )?;
            last = (i - from) % 2;
        }
        out.copy_from_slice(&s.bufs[last][..out.len()]);
        Ok(())
    }

    /// Runs the whole network.
    pub fn forward(
        &self,
        path: Kernels,
        x: &[f32],
        out: &mut [f32],
        s: &mut Scratch,
    ) -> Result<(), StageError> {
        self.forward_from(0, path, x, out, s)
    }
}

fn check_shape(t: &TensorRef<'_>, expected: Shape) -> Result<(), LoadError> {
    if t.shape != expected {
        return Err(LoadError::ShapeMismatch {
            tensor: t.name,
            expected,
            found: t.shape,
        });
    }
    Ok(())
}

fn cast<'w, T: bytemuck::AnyBitPattern>(
    t: &TensorRef<'w>,
    raw: &'w [u8],
) -> Result<&'w [T], LoadError> {
    bytemuck::try_cast_slice(raw).map_err(|_| LoadError::BadTensorData {
        tensor: t.name,
        offset: 0,
        len: raw.len() as u64,
    })
}

fn all_finite(t: &TensorRef<'_>, v: impl Iterator<Item = f32>) -> Result<(), LoadError> {
    match v.enumerate().find(|(_, x)| !x.is_finite()) {
        Some((index, _)) => Err(LoadError::NonFiniteWeight {
            tensor: t.name,
            index: index as u64,
        }),
        None => Ok(()),
    }
}

/// Binds an f32 tensor of a given shape (biases).
pub fn bind_f32<'w>(t: TensorRef<'w>, shape: Shape) -> Result<&'w [f32], LoadError> {
    check_shape(&t, shape)?;
    if t.dtype != Dtype::F32 {
        return Err(LoadError::DtypeMismatch {
            tensor: t.name,
            found: t.dtype as u8,
        });
    }
    let v: &[f32] = cast(&t, t.data)?;
    all_finite(&t, v.iter().copied())?;
    Ok(v)
}

fn bind_weights<'w>(t: TensorRef<'w>, rows: usize, cols: usize) -> Result<Weights<'w>, LoadError> {
    check_shape(&t, Shape::matrix(rows, cols))?;
    let bad = LoadError::BadTensorData {
        tensor: t.name,
        offset: 0,
        len: t.data.len() as u64,
    };
    Ok(match t.dtype {
        Dtype::F32 => {
            let v: &[f32] = cast(&t, t.data)?;
            all_finite(&t, v.iter().copied())?;
            Weights::F32(MatRef::new(v, rows, cols, cols).ok_or(bad)?)
        }
        Dtype::F16 => {
            let v: &[f16] = cast(&t, t.data)?;
            all_finite(&t, v.iter().map(|h| h.to_f32()))?;
            Weights::F16(MatRef::new(v, rows, cols, cols).ok_or(bad)?)
        }
        Dtype::I8 => {
            if cols > MAX_INT8_INPUT {
                return Err(LoadError::CapacityExceeded {
                    what: "int8 layer input width",
                    value: cols as u64,
                    max: MAX_INT8_INPUT as u64,
                });
            }
            let q: &[i8] = cast(&t, t.data)?;
            let scales: &[f32] = cast(&t, t.scales.ok_or(bad)?)?;
            if let Some(index) = scales.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(LoadError::NonFiniteWeight {
                    tensor: t.name,
                    index: index as u64,
                });
            }
            if let Some(index) = q.iter().position(|&v| v == i8::MIN) {
                // -128 is outside the symmetric range [-127, 127].
                return Err(LoadError::NonFiniteWeight {
                    tensor: t.name,
                    index: index as u64,
                });
            }
            Weights::I8 {
                q: MatRef::new(q, rows, cols, cols).ok_or(bad)?,
                scales,
            }
        }
    })
}
