//! Graph contracts: the tensors a stage expects of a graph (names, element types, shapes)
//! and the check that names what does not fit.

use ort::value::ValueType;

/// A tensor of a graph's interface: name, element type, shape (−1 = dynamic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// Name.
    pub name: String,
    /// Element type, e.g. `f32`, `i64`.
    pub dtype: String,
    /// Dimensions, −1 when dynamic.
    pub shape: Vec<i64>,
    /// The graph's symbolic name of each dimension (empty when it has none).
    pub symbols: Vec<String>,
}

impl TensorSpec {
    /// The shape with symbolic dimensions by name, e.g. `[1, num_points, 3]` (`?` for a
    /// dynamic dimension without a name).
    pub fn shape_text(&self) -> String {
        let dims: Vec<String> = self
            .shape
            .iter()
            .enumerate()
            .map(|(i, d)| match (d, self.symbols.get(i).filter(|s| !s.is_empty())) {
                (d, _) if *d >= 0 => d.to_string(),
                (_, Some(sym)) => sym.clone(),
                _ => "?".into(),
            })
            .collect();
        format!("[{}]", dims.join(", "))
    }
}

impl std::fmt::Display for TensorSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> =
            self.shape.iter().map(|d| if *d < 0 { "?".into() } else { d.to_string() }).collect();
        write!(f, "{} {}[{}]", self.name, self.dtype, dims.join(","))
    }
}

/// What the contract requires of one tensor: dims `None` are free.
#[derive(Debug, Clone)]
pub struct Expect {
    /// Name.
    pub name: &'static str,
    /// Element type.
    pub dtype: &'static str,
    /// Required dimensions (`None` = any); the length is the rank.
    pub dims: Vec<Option<i64>>,
}

impl Expect {
    /// An `f32` tensor.
    pub fn f32(name: &'static str, dims: Vec<Option<i64>>) -> Self {
        Self { name, dtype: "f32", dims }
    }
}

impl std::fmt::Display for Expect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> =
            self.dims.iter().map(|d| d.map_or("?".into(), |v| v.to_string())).collect();
        write!(f, "{} {}[{}]", self.name, self.dtype, dims.join(","))
    }
}

/// A graph interface curate knows: the tensors a stage binds by name. Outputs beyond these
/// are allowed (never read); inputs beyond these and the optional ones are not (a run could
/// not feed them).
#[derive(Debug, Clone)]
pub struct Contract {
    /// Which graph, e.g. "SAM3 vision encoder".
    pub what: &'static str,
    /// Required inputs.
    pub inputs: Vec<Expect>,
    /// Required outputs.
    pub outputs: Vec<Expect>,
    /// Inputs the stage feeds when the graph declares them.
    pub optional_inputs: Vec<&'static str>,
}

impl Contract {
    /// What keeps a graph with these tensors from fitting, one line each (empty: it fits).
    pub fn problems(&self, inputs: &[TensorSpec], outputs: &[TensorSpec]) -> Vec<String> {
        let mut problems = Vec::new();
        for (kind, expected, found) in
            [("input", &self.inputs, inputs), ("output", &self.outputs, outputs)]
        {
            for e in expected {
                match found.iter().find(|f| f.name == e.name) {
                    None => problems.push(format!("missing {kind} `{e}`")),
                    Some(f) => {
                        let rank_ok = f.shape.len() == e.dims.len();
                        let dims_ok = rank_ok
                            && e.dims
                                .iter()
                                .zip(&f.shape)
                                .all(|(want, got)| want.is_none_or(|w| *got < 0 || *got == w));
                        if f.dtype != e.dtype || !dims_ok {
                            problems.push(format!("{kind} expected `{e}`, found `{f}`"));
                        }
                    }
                }
            }
        }
        for f in inputs {
            if !self.inputs.iter().any(|e| e.name == f.name)
                && !self.optional_inputs.contains(&f.name.as_str())
            {
                problems.push(format!("unexpected input `{f}`"));
            }
        }
        problems
    }
}

/// A graph tensor's element type, shape and symbolic dimensions, for messages.
pub(super) fn dtype_name(t: &ValueType) -> (String, Vec<i64>, Vec<String>) {
    match t {
        ValueType::Tensor { ty, shape, dimension_symbols } => {
            let name = match format!("{ty:?}").as_str() {
                "Float32" => "f32".to_string(),
                "Float16" => "f16".to_string(),
                "Int64" => "i64".to_string(),
                "Int32" => "i32".to_string(),
                "Uint8" => "u8".to_string(),
                "Bool" => "bool".to_string(),
                other => other.to_lowercase(),
            };
            (name, shape.iter().copied().collect(), dimension_symbols.iter().cloned().collect())
        }
        other => (format!("{other:?}"), Vec::new(), Vec::new()),
    }
}
