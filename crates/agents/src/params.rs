//! A module's float parameters as one flat host vector, and back.
//!
//! The optimizers of [`crate::optim`] update this vector; checkpoints store it. The layout
//! (each parameter's path in the module tree, shape and offset) is fixed by the module's
//! structure, so a checkpoint can say exactly which parameter does not fit.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor, TensorData};

/// Where one parameter tensor sits in the flat vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamSlot {
    /// Its path in the module tree, e.g. `trunk.layers.0.weight`.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Index of its first value.
    pub offset: usize,
}

impl ParamSlot {
    /// The module path, without the `#index` the layout appends.
    pub fn path(&self) -> &str {
        self.name.rsplit_once('#').map_or(&self.name, |(p, _)| p)
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether it holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The slots of every float parameter, in the module's visiting order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ParamLayout {
    /// One per parameter tensor.
    pub slots: Vec<ParamSlot>,
}

impl ParamLayout {
    /// Total number of values.
    pub fn len(&self) -> usize {
        self.slots.last().map(|s| s.offset + s.len()).unwrap_or(0)
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A layout's parameters found by module path (a slot's name without its `#index`): how a
/// network spec's parameters are bound to their offsets. [`ParamIndex::finish`] refuses a
/// layout with parameters nobody asked for.
pub struct ParamIndex<'a> {
    by_path: std::collections::HashMap<&'a str, usize>,
    layout: &'a ParamLayout,
    taken: Vec<bool>,
}

impl<'a> ParamIndex<'a> {
    /// The index of `layout`.
    pub fn new(layout: &'a ParamLayout) -> Self {
        Self {
            by_path: layout
                .slots
                .iter()
                .enumerate()
                .map(|(i, s)| (s.path(), i))
                .collect(),
            layout,
            taken: vec![false; layout.slots.len()],
        }
    }

    /// The offset of the parameter at `path`, which must have `shape`.
    pub fn offset(&mut self, path: &str, shape: &[usize]) -> Result<usize, String> {
        let i = *self
            .by_path
            .get(path)
            .ok_or_else(|| format!("the network has no parameter `{path}`"))?;
        let slot = &self.layout.slots[i];
        if slot.shape != shape {
            return Err(format!(
                "`{}` has shape {:?}, the spec says {shape:?}",
                slot.name, slot.shape
            ));
        }
        self.taken[i] = true;
        Ok(slot.offset)
    }

    /// Ok when every parameter of the layout was asked for.
    pub fn finish(self) -> Result<(), String> {
        match self.taken.iter().position(|t| !t) {
            None => Ok(()),
            Some(i) => Err(format!(
                "the network's parameter `{}` is not in the spec",
                self.layout.slots[i].name
            )),
        }
    }
}

/// Tracks the path through `enter_module` / `exit_module`.
#[derive(Default)]
struct Path(Vec<String>);

impl Path {
    fn enter(&mut self, name: &str) {
        self.0.push(name.to_string());
    }
    fn exit(&mut self) {
        self.0.pop();
    }
    fn name(&self, leaf_index: usize) -> String {
        // Leaves (weight, bias, gamma, ...) are not entered as modules: the visiting order
        // names them within their parent.
        if self.0.is_empty() {
            format!("param{leaf_index}")
        } else {
            self.0.join(".")
        }
    }
}

struct Flatten<'a> {
    path: Path,
    values: Vec<f32>,
    layout: ParamLayout,
    grads: Option<&'a Gradients>,
}

impl ModuleVisitor for Flatten<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.enter(name);
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let tensor = param.val();
        let shape = tensor.dims().to_vec();
        let n: usize = shape.iter().product();
        let offset = self.values.len();
        let data = match self.grads {
            None => Some(tensor),
            Some(grads) => tensor.grad(grads),
        };
        match data {
            Some(t) => self.values.extend(
                t.into_data()
                    .convert::<f32>()
                    .try_to_vec::<f32>()
                    .expect("float parameters convert to f32"),
            ),
            // A parameter the loss does not reach has a zero gradient.
            None => self.values.resize(offset + n, 0.0),
        }
        let name = format!(
            "{}#{}",
            self.path.name(self.layout.slots.len()),
            self.layout.slots.len()
        );
        self.layout.slots.push(ParamSlot {
            name,
            shape,
            offset,
        });
    }
}

/// The parameters' values, flat, and their layout.
pub fn flatten<M: Module>(module: &M) -> (Vec<f32>, ParamLayout) {
    let mut v = Flatten {
        path: Path::default(),
        values: Vec::new(),
        layout: ParamLayout::default(),
        grads: None,
    };
    module.visit(&mut v);
    (v.values, v.layout)
}

/// The gradients of the parameters, flat in the same layout (zero where a parameter got none).
pub fn flatten_grads<M: Module>(module: &M, grads: &Gradients) -> Vec<f32> {
    let mut v = Flatten {
        path: Path::default(),
        values: Vec::new(),
        layout: ParamLayout::default(),
        grads: Some(grads),
    };
    module.visit(&mut v);
    v.values
}

struct Load<'a> {
    values: &'a [f32],
    layout: &'a ParamLayout,
    index: usize,
}

impl ModuleMapper for Load<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let slot = &self.layout.slots[self.index];
        self.index += 1;
        assert_eq!(
            tensor.dims().to_vec(),
            slot.shape,
            "parameter {} changed shape",
            slot.name
        );
        let values = self.values[slot.offset..slot.offset + slot.len()].to_vec();
        let mut fresh = Tensor::<D>::from_data(
            TensorData::new(values, slot.shape.clone()),
            &tensor.device(),
        );
        if tensor.is_require_grad() {
            fresh = fresh.require_grad();
        }
        Param::from_mapped_value(id, fresh, mapper)
    }
}

/// The module with its parameters replaced by `values` (laid out as `layout`, which must be
/// the module's own: see [`flatten`]). Parameter ids are kept.
pub fn load<M: Module>(module: M, values: &[f32], layout: &ParamLayout) -> M {
    assert_eq!(values.len(), layout.len(), "values of another layout");
    let mut mapper = Load {
        values,
        layout,
        index: 0,
    };
    module.map(&mut mapper)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::MlpTrunkConfig;
    use burn::tensor::Device;

    #[test]
    fn flatten_then_load_round_trips_and_grads_share_the_layout() {
        let device = Device::flex().autodiff();
        let trunk = MlpTrunkConfig {
            layers: 2,
            width: 3,
            layer_norm: true,
        }
        .init(2, &device);
        let (values, layout) = flatten(&trunk);
        // 2×3 + 3 (layer 0), 3×3 + 3 (layer 1), 2 LayerNorms of 3 + 3.
        assert_eq!(layout.len(), 6 + 3 + 9 + 3 + 12);
        assert_eq!(values.len(), layout.len());
        let doubled: Vec<f32> = values.iter().map(|x| 2.0 * x + 1.0).collect();
        let trunk = load(trunk, &doubled, &layout);
        let (again, layout2) = flatten(&trunk);
        assert_eq!(again, doubled);
        assert_eq!(layout, layout2);
        // Gradients of sum(output) line up with the parameters; every slot gets one.
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.5f32, -1.0], [1, 2]), &device);
        let grads = trunk.forward(x).sum().backward();
        let g = flatten_grads(&trunk, &grads);
        assert_eq!(g.len(), layout.len());
        assert!(g.iter().any(|&v| v != 0.0));
    }
}
