//! Just enough of an ONNX file's protobuf to follow one output back through its nodes:
//! node op types, inputs and outputs, initializer and `Constant` names with their element
//! counts. ONNX Runtime's API shows a graph's interface only; `models inspect` uses this to
//! tell how an output is computed (whether the SAM3 encoder adds the no-memory embedding).

use std::collections::BTreeMap;

/// One node.
#[derive(Debug, Clone, Default)]
pub struct Node {
    /// `op_type`.
    pub op: String,
    /// Input value names.
    pub inputs: Vec<String>,
    /// Output value names.
    pub outputs: Vec<String>,
}

/// The main graph's nodes and constants.
#[derive(Debug, Clone, Default)]
pub struct Graph {
    /// Nodes in file order.
    pub nodes: Vec<Node>,
    /// Initializers and `Constant` outputs: name → element count (`None` when unknown).
    pub constants: BTreeMap<String, Option<u64>>,
}

/// A malformed protobuf.
#[derive(Debug, thiserror::Error)]
#[error("not a readable ONNX protobuf: {0}")]
pub struct ParseError(&'static str);

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

enum Field<'a> {
    Varint(u64),
    Bytes(&'a [u8]),
    Other,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn varint(&mut self) -> Result<u64, ParseError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.pos).ok_or(ParseError("truncated varint"))?;
            self.pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(ParseError("varint too long"))
    }

    /// The next field: its number and value; `None` at the end.
    fn next(&mut self) -> Result<Option<(u64, Field<'a>)>, ParseError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = match key & 7 {
            0 => Field::Varint(self.varint()?),
            1 => {
                self.skip(8)?;
                Field::Other
            }
            2 => {
                let n = self.varint()? as usize;
                let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
                let end = end.ok_or(ParseError("truncated field"))?;
                let bytes = &self.buf[self.pos..end];
                self.pos = end;
                Field::Bytes(bytes)
            }
            5 => {
                self.skip(4)?;
                Field::Other
            }
            _ => return Err(ParseError("unsupported wire type")),
        };
        Ok(Some((key >> 3, field)))
    }

    fn skip(&mut self, n: usize) -> Result<(), ParseError> {
        if self.pos + n > self.buf.len() {
            return Err(ParseError("truncated fixed field"));
        }
        self.pos += n;
        Ok(())
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A `TensorProto`'s name and element count (the product of its dims).
fn tensor(buf: &[u8]) -> Result<(String, u64), ParseError> {
    let (mut name, mut count) = (String::new(), 1u64);
    let mut r = Reader::new(buf);
    while let Some((num, f)) = r.next()? {
        match (num, f) {
            (1, Field::Varint(d)) => count = count.saturating_mul(d),
            (1, Field::Bytes(packed)) => {
                let mut p = Reader::new(packed);
                while p.pos < packed.len() {
                    count = count.saturating_mul(p.varint()?);
                }
            }
            (8, Field::Bytes(b)) => name = text(b),
            _ => {}
        }
    }
    Ok((name, count))
}

/// Parses a `ModelProto`'s main graph.
pub fn parse(model: &[u8]) -> Result<Graph, ParseError> {
    let mut graph = Graph::default();
    let mut r = Reader::new(model);
    let mut found = false;
    while let Some((num, f)) = r.next()? {
        if let (7, Field::Bytes(g)) = (num, f) {
            found = true;
            parse_graph(g, &mut graph)?;
        }
    }
    if !found {
        return Err(ParseError("no graph"));
    }
    Ok(graph)
}

fn parse_graph(buf: &[u8], graph: &mut Graph) -> Result<(), ParseError> {
    let mut r = Reader::new(buf);
    while let Some((num, f)) = r.next()? {
        match (num, f) {
            (1, Field::Bytes(n)) => {
                let node = parse_node(n, graph)?;
                graph.nodes.push(node);
            }
            (5, Field::Bytes(t)) => {
                let (name, count) = tensor(t)?;
                graph.constants.insert(name, Some(count));
            }
            _ => {}
        }
    }
    Ok(())
}

fn parse_node(buf: &[u8], graph: &mut Graph) -> Result<Node, ParseError> {
    let mut node = Node::default();
    let mut value_count = None;
    let mut r = Reader::new(buf);
    while let Some((num, f)) = r.next()? {
        match (num, f) {
            (1, Field::Bytes(b)) => node.inputs.push(text(b)),
            (2, Field::Bytes(b)) => node.outputs.push(text(b)),
            (4, Field::Bytes(b)) => node.op = text(b),
            // AttributeProto: a `Constant`'s `value` tensor (field 5 `t`).
            (5, Field::Bytes(a)) => {
                let mut ar = Reader::new(a);
                while let Some((an, af)) = ar.next()? {
                    if let (5, Field::Bytes(t)) = (an, af) {
                        value_count = Some(tensor(t)?.1);
                    }
                }
            }
            _ => {}
        }
    }
    if node.op == "Constant" {
        for o in &node.outputs {
            graph.constants.insert(o.clone(), value_count);
        }
    }
    Ok(node)
}

/// Ops that only move or reshape values.
const LAYOUT_OPS: [&str; 8] =
    ["Reshape", "Transpose", "Identity", "Flatten", "Squeeze", "Unsqueeze", "Cast", "Expand"];

/// How an output is made, walking back through layout-only ops.
#[derive(Debug, Clone, PartialEq)]
pub enum AddedConstant {
    /// An `Add` of a constant (its name and element count) is on the way.
    Found {
        /// The constant's name.
        name: String,
        /// Its element count.
        elements: Option<u64>,
    },
    /// The walk reached this op without an `Add` of a constant.
    None {
        /// The op that computes the value.
        op: String,
    },
    /// Not decidable from the graph (an `Add` of two computed values, or no producer).
    Unknown(String),
}

impl Graph {
    /// Whether `output` is some value plus a constant, possibly reshaped after.
    pub fn added_constant(&self, output: &str) -> AddedConstant {
        let producer: BTreeMap<&str, &Node> = self
            .nodes
            .iter()
            .flat_map(|n| n.outputs.iter().map(move |o| (o.as_str(), n)))
            .collect();
        let mut value = output.to_string();
        for _ in 0..64 {
            let Some(node) = producer.get(value.as_str()) else {
                return AddedConstant::Unknown(format!("no node computes `{value}`"));
            };
            if LAYOUT_OPS.contains(&node.op.as_str()) {
                value = node.inputs.first().cloned().unwrap_or_default();
                continue;
            }
            if node.op == "Add" {
                if let Some(c) = node.inputs.iter().find(|i| self.constants.contains_key(*i)) {
                    return AddedConstant::Found { name: c.clone(), elements: self.constants[c] };
                }
                return AddedConstant::Unknown("an Add of two computed values".into());
            }
            // A constant added after a biased linear op can be folded into its bias (the
            // TorchScript exporter does so): the graph alone cannot tell.
            let biased = matches!(node.op.as_str(), "Conv" | "ConvTranspose" | "Gemm")
                && node.inputs.get(2).is_some_and(|b| !b.is_empty());
            if biased {
                return AddedConstant::Unknown(format!(
                    "it comes from a `{}` with a bias, into which an exporter may have folded a constant",
                    node.op
                ));
            }
            return AddedConstant::None { op: node.op.clone() };
        }
        AddedConstant::Unknown("too many layout ops".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_bytes(num: u64, b: &[u8]) -> Vec<u8> {
        let mut v = vec![((num << 3) | 2) as u8, b.len() as u8];
        v.extend_from_slice(b);
        v
    }

    fn node(op: &str, inputs: &[&str], outputs: &[&str]) -> Vec<u8> {
        let mut n = Vec::new();
        for i in inputs {
            n.extend(field_bytes(1, i.as_bytes()));
        }
        for o in outputs {
            n.extend(field_bytes(2, o.as_bytes()));
        }
        n.extend(field_bytes(4, op.as_bytes()));
        field_bytes(1, &n)
    }

    fn model(nodes: &[Vec<u8>], init: &str, dims: &[u8]) -> Vec<u8> {
        let mut g: Vec<u8> = nodes.concat();
        let mut t = Vec::new();
        for &d in dims {
            t.extend([1 << 3, d]);
        }
        t.extend(field_bytes(8, init.as_bytes()));
        g.extend(field_bytes(5, &t));
        field_bytes(7, &g)
    }

    #[test]
    fn an_add_of_an_initializer_behind_reshapes_is_found() {
        let m = model(
            &[
                node("Conv", &["x", "w"], &["f"]),
                node("Add", &["f", "mem"], &["g"]),
                node("Transpose", &["g"], &["out"]),
            ],
            "mem",
            &[1, 4, 1],
        );
        let g = parse(&m).unwrap();
        assert_eq!(
            g.added_constant("out"),
            AddedConstant::Found { name: "mem".into(), elements: Some(4) }
        );
        // A Conv without bias: nothing added; with a bias: the add may be folded into it.
        assert_eq!(g.added_constant("f"), AddedConstant::None { op: "Conv".into() });
        let m = model(&[node("Conv", &["x", "w", "b"], &["f"])], "b", &[4]);
        assert!(
            matches!(parse(&m).unwrap().added_constant("f"), AddedConstant::Unknown(w) if w.contains("bias"))
        );
        assert!(matches!(g.added_constant("nothing"), AddedConstant::Unknown(_)));
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(parse(&[0x3a, 0x7f, 1, 2]).is_err());
        assert!(parse(b"").is_err());
    }
}
