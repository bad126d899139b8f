//! State dicts: safetensors files keyed by the reference's state-dict names, and the
//! `VarBuilder` every module is built through (candle-style: a module asks for its tensors by
//! the reference's names, so loading a PyTorch state dict needs no mapping table).
//!
//! A builder either *loads* (tensors come from a [`StateDict`], shapes are checked) or *inits*
//! (tensors are drawn from the seeded device RNG with the reference's initialiser). Loading
//! never stops at the first problem: [`VarBuilder::finish`] reports every missing, extra,
//! mis-shaped and conflicting (aliased) tensor at once (architecture.md, "Parity contract").

use crate::util::fs::write_atomic;
use burn::module::Param;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// Errors of the model code. Each names the file, tensor or shape involved.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: cannot write: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: not a safetensors file: {message}")]
    Safetensors { path: PathBuf, message: String },
    #[error("tensor `{name}`: unsupported dtype {dtype} (expected F32, I64 or U8)")]
    Dtype { name: String, dtype: String },
    #[error("tensor `{name}` not found{}", context.as_ref().map(|c| format!(" in {c}")).unwrap_or_default())]
    NotFound { name: String, context: Option<String> },
    #[error("{0}")]
    Load(#[from] LoadError),
    #[error("the checkpoint is a `{found}` SPECI state dict, the config asks for `{expected}`; {problems}")]
    WrongVariant { expected: String, found: String, problems: LoadError },
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
}

/// What went wrong when a state dict was mapped onto a module: every problem, not just the first.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct LoadError {
    /// (name, expected shape) of tensors the module needs and the state dict lacks.
    pub missing: Vec<(String, Vec<usize>)>,
    /// (name, found shape) of tensors in the state dict that no module asked for.
    pub extra: Vec<(String, Vec<usize>)>,
    /// (name, expected shape, found shape).
    pub mismatched: Vec<(String, Vec<usize>, Vec<usize>)>,
    /// (alias, name): the state dict gives a second name of a shared tensor other values than the
    /// name itself (torch would keep whichever it happens to copy last).
    pub conflicting: Vec<(String, String)>,
}

impl LoadError {
    pub fn is_empty(&self) -> bool {
        self.missing.is_empty() && self.extra.is_empty() && self.mismatched.is_empty() && self.conflicting.is_empty()
    }
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "state dict does not match the model: {} missing, {} extra, {} mis-shaped",
            self.missing.len(),
            self.extra.len(),
            self.mismatched.len()
        )?;
        if self.conflicting.is_empty() {
            writeln!(f)?
        } else {
            writeln!(f, ", {} conflicting", self.conflicting.len())?
        }
        for (name, shape) in &self.missing {
            writeln!(f, "  missing    {name}: expected shape {shape:?}")?;
        }
        for (name, shape) in &self.extra {
            writeln!(f, "  extra      {name}: found shape {shape:?}, not part of the model")?;
        }
        for (name, want, got) in &self.mismatched {
            writeln!(f, "  mis-shaped {name}: expected shape {want:?}, found {got:?}")?;
        }
        for (alias, name) in &self.conflicting {
            writeln!(f, "  conflicting {alias}: other values than {name}, the tensor it names")?;
        }
        Ok(())
    }
}

impl std::error::Error for LoadError {}

/// Host-side tensor values as stored in a safetensors file.
#[derive(Debug, Clone, PartialEq)]
pub enum HostData {
    F32(Vec<f32>),
    I64(Vec<i64>),
    U8(Vec<u8>),
}

/// One tensor of a state dict, on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: HostData,
}

impl HostTensor {
    pub fn f32(shape: Vec<usize>, values: Vec<f32>) -> Self {
        HostTensor { shape, data: HostData::F32(values) }
    }

    /// The values as f32 (integers converted); what the comparisons and float loads use.
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            HostData::F32(v) => v.clone(),
            HostData::I64(v) => v.iter().map(|&x| x as f32).collect(),
            HostData::U8(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }

    /// A float tensor on `device` (no gradient tracking).
    pub fn to_tensor<const D: usize>(&self, name: &str, device: &Device) -> Result<Tensor<D>, ModelError> {
        if self.shape.len() != D {
            return Err(ModelError::Invalid {
                what: format!("tensor `{name}`"),
                message: format!("expected rank {D}, found shape {:?}", self.shape),
            });
        }
        Ok(Tensor::from_data(TensorData::new(self.to_f32(), self.shape.clone()), device))
    }
}

/// A state dict: tensor name -> host tensor, sorted by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateDict {
    pub tensors: BTreeMap<String, HostTensor>,
}

impl StateDict {
    /// Read a safetensors file (F32, I64 and U8 tensors; the golden files and torch state dicts).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io { path: path.to_owned(), source })?;
        Self::from_safetensors_bytes(&bytes, path)
    }

    /// Parse safetensors bytes (a file's contents, or `safetensors.torch.save` from the embedded
    /// reference); `origin` names where they came from in errors.
    pub fn from_safetensors_bytes(bytes: &[u8], origin: &Path) -> Result<Self, ModelError> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| ModelError::Safetensors { path: origin.to_owned(), message: e.to_string() })?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let data = decode(&name, view.dtype(), view.data())?;
            tensors.insert(name, HostTensor { shape: view.shape().to_vec(), data });
        }
        Ok(StateDict { tensors })
    }

    /// Write as safetensors (f32 / i64 / u8 little-endian), readable by `safetensors.torch.load_file`.
    /// Atomic ([`write_atomic`]), so a crash never leaves half a file.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let bytes = self.to_safetensors_bytes()?;
        write_atomic(path, bytes).map_err(|e| ModelError::Write { path: path.to_owned(), message: e.to_string() })
    }

    /// The safetensors encoding `save` writes (readable by `safetensors.torch.load`).
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let encoded: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| {
                let (dtype, bytes) = match &t.data {
                    HostData::F32(v) => (safetensors::Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                    HostData::I64(v) => (safetensors::Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                    HostData::U8(v) => (safetensors::Dtype::U8, v.clone()),
                };
                (name.clone(), dtype, t.shape.clone(), bytes)
            })
            .collect();
        let mut views = Vec::with_capacity(encoded.len());
        for (name, dtype, shape, bytes) in &encoded {
            let view = safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                .map_err(|e| ModelError::Invalid { what: format!("tensor `{name}`"), message: e.to_string() })?;
            views.push((name.clone(), view));
        }
        safetensors::serialize(views, &None)
            .map_err(|e| ModelError::Invalid { what: "safetensors encoding".to_owned(), message: e.to_string() })
    }

    /// The tensors whose names start with `prefix`, with the prefix removed
    /// (golden files: `param.` gives the module's state dict).
    pub fn strip_prefix(&self, prefix: &str) -> StateDict {
        let tensors = self
            .tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(prefix).map(|rest| (rest.to_owned(), v.clone())))
            .collect();
        StateDict { tensors }
    }

    pub fn get(&self, name: &str) -> Result<&HostTensor, ModelError> {
        self.tensors.get(name).ok_or_else(|| ModelError::NotFound { name: name.to_owned(), context: None })
    }
}

fn decode(name: &str, dtype: safetensors::Dtype, bytes: &[u8]) -> Result<HostData, ModelError> {
    use safetensors::Dtype;
    Ok(match dtype {
        Dtype::F32 => HostData::F32(bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()),
        Dtype::I64 => HostData::I64(bytes.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect()),
        Dtype::U8 | Dtype::BOOL => HostData::U8(bytes.to_vec()),
        other => return Err(ModelError::Dtype { name: name.to_owned(), dtype: format!("{other:?}") }),
    })
}

/// Serialises seeded sections: the device RNG is global (burn may seed it process-wide), so two
/// threads drawing at once would interleave their streams.
static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Run `f` with the device RNG seeded with `seed` and no other seeded section running: everything
/// `f` draws (parameter init, codebook draws) is then reproducible bit for bit.
pub fn with_seed<R>(device: &Device, seed: u64, f: impl FnOnce() -> R) -> R {
    let _guard = SEEDED.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    device.seed(seed);
    f()
}

/// How a fresh parameter is drawn (the PyTorch initialisers the reference uses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    Zeros,
    Ones,
    /// U(lo, hi).
    Uniform(f64, f64),
    /// N(0, std^2).
    Normal(f64),
    /// nn.Linear / nn.Conv2d default: kaiming-uniform with a = sqrt(5), i.e. U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    TorchDefault {
        fan_in: usize,
    },
    /// xavier_uniform_ with gain 1: U(-b, b), b = sqrt(6 / (fan_in + fan_out)).
    XavierUniform {
        fan_in: usize,
        fan_out: usize,
    },
    /// kaiming_normal_(mode="fan_out", nonlinearity="relu"): N(0, 2 / fan_out).
    KaimingNormalFanOut {
        fan_out: usize,
    },
}

impl Init {
    fn distribution(self) -> Option<Distribution> {
        let bound = |b: f64| Distribution::Uniform(-b, b);
        match self {
            Init::Zeros | Init::Ones => None,
            Init::Uniform(lo, hi) => Some(Distribution::Uniform(lo, hi)),
            Init::Normal(std) => Some(Distribution::Normal(0.0, std)),
            Init::TorchDefault { fan_in } => Some(bound(1.0 / (fan_in as f64).sqrt())),
            Init::XavierUniform { fan_in, fan_out } => Some(bound((6.0 / (fan_in + fan_out) as f64).sqrt())),
            Init::KaimingNormalFanOut { fan_out } => Some(Distribution::Normal(0.0, (2.0 / fan_out as f64).sqrt())),
        }
    }

    fn draw<const D: usize>(self, shape: [usize; D], device: &Device) -> Tensor<D> {
        match (self, self.distribution()) {
            (Init::Ones, _) => Tensor::ones(shape, device),
            (_, Some(dist)) => Tensor::random(shape, dist, device),
            _ => Tensor::zeros(shape, device),
        }
    }
}

/// A leaf tensor of any rank, kept by name so gradients and values can be read back by name.
#[derive(Debug, Clone)]
pub enum AnyTensor {
    D1(Tensor<1>),
    D2(Tensor<2>),
    D3(Tensor<3>),
    D4(Tensor<4>),
}

macro_rules! any_tensor_map {
    ($self:expr, $t:ident => $body:expr) => {
        match $self {
            AnyTensor::D1($t) => $body,
            AnyTensor::D2($t) => $body,
            AnyTensor::D3($t) => $body,
            AnyTensor::D4($t) => $body,
        }
    };
}

impl AnyTensor {
    pub fn shape(&self) -> Vec<usize> {
        any_tensor_map!(self, t => t.dims().to_vec())
    }

    pub fn to_host(&self) -> HostTensor {
        any_tensor_map!(self, t => HostTensor::f32(t.dims().to_vec(), to_vec_f32(t)))
    }

    /// The gradient of this leaf in `grads`, on the host; `None` if the loss does not depend on it.
    pub fn grad(&self, grads: &burn::tensor::Gradients) -> Option<HostTensor> {
        any_tensor_map!(self, t => t.grad(grads).map(|g| HostTensor::f32(g.dims().to_vec(), to_vec_f32(&g))))
    }
}

/// A tensor's values on the host as f32 (any float dtype converted).
pub fn to_vec_f32<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().try_into_vec_as::<f32>().expect("a float tensor converts to f32")
}

/// Every parameter and buffer a builder created, by its state-dict name.
#[derive(Debug, Clone, Default)]
pub struct ParamTable {
    /// Trainable parameters as built (gradients are tracked on an autodiff device). A codebook
    /// expansion or an optimizer step replaces a module's tensors: then read the module itself,
    /// with [`ParamTable::export`] and [`ParamTable::grads`].
    pub params: BTreeMap<String, AnyTensor>,
    /// Buffers (running statistics, position grids): saved and loaded, never trained.
    pub buffers: BTreeMap<String, AnyTensor>,
    /// Second names of shared tensors (alias -> parameter name), as torch writes both.
    pub aliases: BTreeMap<String, String>,
    /// Parameter id -> state-dict name (what an optimizer sees -> what a checkpoint says).
    pub names: std::collections::HashMap<burn::module::ParamId, String>,
    /// Running-statistics buffer id -> state-dict name (BatchNorm's running mean / variance).
    pub running: std::collections::HashMap<burn::module::ParamId, String>,
    /// Non-float entries kept verbatim from a loaded state dict.
    pub bookkeeping: BTreeMap<String, HostTensor>,
    /// Step counters the modules advance (BatchNorm's `num_batches_tracked`), shared with them.
    pub counters: BTreeMap<String, Counter>,
}

/// An int64 step counter shared by a module and its [`ParamTable`]: BatchNorm increments its
/// `num_batches_tracked` in every training-mode forward, as torch does, and the export writes the
/// current count. Clones of a module share the counter, as they share burn's running statistics.
#[derive(Debug, Clone, Default)]
pub struct Counter(std::sync::Arc<std::sync::atomic::AtomicI64>);

impl Counter {
    pub fn new(value: i64) -> Self {
        Counter(std::sync::Arc::new(std::sync::atomic::AtomicI64::new(value)))
    }

    pub fn get(&self) -> i64 {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn increment(&self) {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

impl ParamTable {
    /// The gradients in `grads` of `module`'s current parameters, by state-dict name (parameters
    /// the loss does not reach are absent).
    pub fn grads<M: burn::module::Module>(
        &self,
        module: &M,
        grads: &burn::tensor::Gradients,
    ) -> BTreeMap<String, HostTensor> {
        struct Grads<'a> {
            table: &'a ParamTable,
            grads: &'a burn::tensor::Gradients,
            out: BTreeMap<String, HostTensor>,
        }
        impl burn::module::ModuleVisitor for Grads<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let name = self.table.names.get(&param.id);
                if let (Some(name), Some(g)) = (name, param.val().grad(self.grads)) {
                    self.out.insert(name.clone(), HostTensor::f32(g.dims().to_vec(), to_vec_f32(&g)));
                }
            }
        }
        let mut v = Grads { table: self, grads, out: BTreeMap::new() };
        module.visit(&mut v);
        v.out
    }

    /// The state dict of `module` as it is now (e.g. after training): parameters and running
    /// statistics read from the module by id, constant buffers, aliases and bookkeeping entries
    /// from the build, counters at their current value. Names are the reference's;
    /// `safetensors.torch.load_file` + `load_state_dict` read it back.
    pub fn export<M: burn::module::Module>(&self, module: &M) -> StateDict {
        struct Export<'a> {
            table: &'a ParamTable,
            out: BTreeMap<String, HostTensor>,
        }
        impl burn::module::ModuleVisitor for Export<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(name) = self.table.names.get(&param.id).or_else(|| self.table.running.get(&param.id)) {
                    let t = param.val();
                    self.out.insert(name.clone(), HostTensor::f32(t.dims().to_vec(), to_vec_f32(&t)));
                }
            }
        }
        let mut v = Export { table: self, out: BTreeMap::new() };
        module.visit(&mut v);
        let mut tensors = v.out;
        let running: BTreeSet<&String> = self.running.values().collect();
        for (name, t) in &self.buffers {
            if !running.contains(name) {
                tensors.insert(name.clone(), t.to_host());
            }
        }
        for (name, t) in &self.bookkeeping {
            tensors.insert(name.clone(), t.clone());
        }
        for (name, c) in &self.counters {
            tensors.insert(name.clone(), HostTensor { shape: vec![], data: HostData::I64(vec![c.get()]) });
        }
        for (alias, target) in &self.aliases {
            if let Some(t) = tensors.get(target).cloned() {
                tensors.insert(alias.clone(), t);
            }
        }
        StateDict { tensors }
    }

    /// The state dict of the built module (parameters and buffers), e.g. to save a checkpoint.
    pub fn state_dict(&self) -> StateDict {
        let mut tensors: BTreeMap<String, HostTensor> =
            self.params.iter().chain(&self.buffers).map(|(k, v)| (k.clone(), v.to_host())).collect();
        for (alias, target) in &self.aliases {
            if let Some(t) = tensors.get(target).cloned() {
                tensors.insert(alias.clone(), t);
            }
        }
        StateDict { tensors }
    }
}

/// Current parameter values of `module` by state-dict name (ids recorded in `table` when it was
/// built), e.g. the parameters a training run left.
pub fn named_values<M: burn::module::Module>(
    module: &M,
    table: &ParamTable,
) -> std::collections::HashMap<String, HostTensor> {
    struct Named<'a> {
        table: &'a ParamTable,
        out: std::collections::HashMap<String, HostTensor>,
    }
    impl burn::module::ModuleVisitor for Named<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(name) = self.table.names.get(&param.id) {
                let t = param.val();
                self.out.insert(name.clone(), HostTensor::f32(t.dims().to_vec(), to_vec_f32(&t)));
            }
        }
    }
    let mut v = Named { table, out: std::collections::HashMap::new() };
    module.visit(&mut v);
    v.out
}

struct Builder {
    device: Device,
    source: Option<StateDict>,
    used: BTreeSet<String>,
    problems: LoadError,
    table: ParamTable,
}

/// Builds modules by the reference's names. Cheap to clone; clones share one record.
#[derive(Clone)]
pub struct VarBuilder {
    inner: Rc<RefCell<Builder>>,
    prefix: String,
}

impl VarBuilder {
    /// A builder that loads every tensor from `state` (shapes checked; see [`finish`](Self::finish)).
    pub fn load(state: StateDict, device: &Device) -> Self {
        Self::new(Some(state), device)
    }

    /// A builder that draws fresh parameters from the device RNG, seeded with `seed`: the same seed
    /// and build order give bit-identical parameters, provided nothing else draws meanwhile (build
    /// inside [`with_seed`] when other threads may use the RNG).
    pub fn init(seed: u64, device: &Device) -> Self {
        device.seed(seed);
        Self::new(None, device)
    }

    fn new(source: Option<StateDict>, device: &Device) -> Self {
        let b = Builder {
            device: device.clone(),
            source,
            used: BTreeSet::new(),
            problems: LoadError::default(),
            table: ParamTable::default(),
        };
        VarBuilder { inner: Rc::new(RefCell::new(b)), prefix: String::new() }
    }

    /// A builder one level down: `vb.pp("layers").pp(0)` names `layers.0.*`.
    pub fn pp(&self, name: impl fmt::Display) -> Self {
        let prefix = if self.prefix.is_empty() { name.to_string() } else { format!("{}.{}", self.prefix, name) };
        VarBuilder { inner: self.inner.clone(), prefix }
    }

    pub fn device(&self) -> Device {
        self.inner.borrow().device.clone()
    }

    fn full_name(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_owned()
        } else {
            format!("{}.{}", self.prefix, name)
        }
    }

    /// A trainable parameter `name` of `shape`.
    pub fn param<const D: usize>(&self, name: &str, shape: [usize; D], init: Init) -> Param<Tensor<D>>
    where
        Tensor<D>: IntoAny,
    {
        let tensor = self.tensor(name, shape, init);
        let param = Param::from_tensor(tensor);
        let mut b = self.inner.borrow_mut();
        b.table.params.insert(self.full_name(name), param.val().into_any());
        b.table.names.insert(param.id, self.full_name(name));
        param
    }

    /// A buffer `name` of `shape` (not trained); `init` gives its value when building fresh.
    pub fn buffer<const D: usize>(
        &self,
        name: &str,
        shape: [usize; D],
        value: impl FnOnce(&Device) -> Tensor<D>,
    ) -> Tensor<D>
    where
        Tensor<D>: IntoAny,
    {
        let device = self.device();
        let loaded = self.lookup(name, &shape);
        let tensor = loaded.unwrap_or_else(|| value(&device));
        self.inner.borrow_mut().table.buffers.insert(self.full_name(name), tensor.clone().into_any());
        tensor
    }

    /// A non-float bookkeeping entry (e.g. BatchNorm's `num_batches_tracked`): accepted when loading,
    /// its value is not used by the maths.
    pub fn bookkeeping(&self, name: &str) {
        let full = self.full_name(name);
        let mut b = self.inner.borrow_mut();
        let loaded = b.source.as_ref().and_then(|s| s.tensors.get(&full).cloned());
        let value = loaded.clone().unwrap_or(HostTensor { shape: vec![], data: HostData::I64(vec![0]) });
        if loaded.is_some() {
            b.used.insert(full.clone());
        }
        b.table.bookkeeping.insert(full, value);
    }

    /// A step counter `name` (an int64 scalar in the state dict, e.g. `num_batches_tracked`): the
    /// loaded value, or 0 when building fresh; exported at its current value.
    pub fn counter(&self, name: &str) -> Counter {
        let full = self.full_name(name);
        let mut b = self.inner.borrow_mut();
        let loaded = b.source.as_ref().and_then(|s| s.tensors.get(&full).cloned());
        let value = match &loaded {
            Some(HostTensor { data: HostData::I64(v), .. }) if v.len() == 1 => v[0],
            Some(host) => {
                b.problems.mismatched.push((full.clone(), vec![], host.shape.clone()));
                0
            }
            None => 0,
        };
        if loaded.is_some() {
            b.used.insert(full.clone());
        }
        let counter = Counter::new(value);
        b.table.counters.insert(full, counter.clone());
        counter
    }

    /// A running-statistics buffer (updated in the forward pass, saved, never trained).
    pub fn running<const D: usize>(
        &self,
        name: &str,
        shape: [usize; D],
        value: impl FnOnce(&Device) -> Tensor<D>,
    ) -> burn::module::RunningState<Tensor<D>>
    where
        Tensor<D>: IntoAny,
    {
        let tensor = self.buffer(name, shape, value);
        let id = burn::module::ParamId::new();
        let state = burn::module::RunningState::with_id(id, tensor);
        self.inner.borrow_mut().table.running.insert(id, self.full_name(name));
        state
    }

    /// `name` is a second name of the tensor `target` (both relative to this builder's prefix;
    /// e.g. the code's stray `proprio_mlp` attribute). Accepted when loading, written when saving.
    pub fn alias(&self, name: &str, target: &str) {
        let (full, target) = (self.full_name(name), self.full_name(target));
        let mut b = self.inner.borrow_mut();
        if b.source.as_ref().is_some_and(|s| s.tensors.contains_key(&full)) {
            b.used.insert(full.clone());
        }
        b.table.aliases.insert(full, target);
    }

    fn tensor<const D: usize>(&self, name: &str, shape: [usize; D], init: Init) -> Tensor<D> {
        let device = self.device();
        self.lookup(name, &shape).unwrap_or_else(|| init.draw(shape, &device))
    }

    /// The loaded tensor, or `None` when building fresh or when it is missing / mis-shaped
    /// (recorded; the caller substitutes zeros so the rest of the build still gets checked).
    fn lookup<const D: usize>(&self, name: &str, shape: &[usize; D]) -> Option<Tensor<D>> {
        let full = self.full_name(name);
        let mut b = self.inner.borrow_mut();
        let device = b.device.clone();
        let found = b.source.as_ref().map(|s| s.tensors.get(&full).cloned());
        match found {
            None => None,
            Some(None) => {
                b.problems.missing.push((full, shape.to_vec()));
                Some(Tensor::zeros(*shape, &device))
            }
            Some(Some(host)) => {
                b.used.insert(full.clone());
                if host.shape != shape.as_slice() {
                    b.problems.mismatched.push((full, shape.to_vec(), host.shape.clone()));
                    return Some(Tensor::zeros(*shape, &device));
                }
                Some(Tensor::from_data(TensorData::new(host.to_f32(), host.shape.clone()), &device))
            }
        }
    }

    /// Finish the build: the table of everything created, or every load problem at once.
    pub fn finish(self) -> Result<ParamTable, LoadError> {
        let b = self.inner.borrow();
        let mut problems = b.problems.clone();
        if let Some(source) = &b.source {
            problems.extra = source
                .tensors
                .iter()
                .filter(|(k, _)| !b.used.contains(*k))
                .map(|(k, t)| (k.clone(), t.shape.clone()))
                .collect();
            for (alias, name) in &b.table.aliases {
                if let (Some(a), Some(t)) = (source.tensors.get(alias), source.tensors.get(name)) {
                    if a != t {
                        problems.conflicting.push((alias.clone(), name.clone()));
                    }
                }
            }
        }
        if problems.is_empty() {
            Ok(b.table.clone())
        } else {
            Err(problems)
        }
    }
}

/// Rank-erasure for the parameter table.
pub trait IntoAny {
    fn into_any(self) -> AnyTensor;
}

impl IntoAny for Tensor<1> {
    fn into_any(self) -> AnyTensor {
        AnyTensor::D1(self)
    }
}
impl IntoAny for Tensor<2> {
    fn into_any(self) -> AnyTensor {
        AnyTensor::D2(self)
    }
}
impl IntoAny for Tensor<3> {
    fn into_any(self) -> AnyTensor {
        AnyTensor::D3(self)
    }
}
impl IntoAny for Tensor<4> {
    fn into_any(self) -> AnyTensor {
        AnyTensor::D4(self)
    }
}
