//! The configuration's modes: closed sets of words (`sam3.seam = "roll"`), as enums that
//! read and write the same words, and refuse others naming every allowed one.

/// Defines a mode enum serialised as one of fixed words.
macro_rules! mode {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $word:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum $name {
            $($(#[$vmeta])* $variant),+
        }

        impl $name {
            /// Every mode, in the order the docs list them.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The word in configs and on disk.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $word),+
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = String;

            fn from_str(s: &str) -> Result<Self, String> {
                $name::ALL.iter().copied().find(|m| m.as_str() == s).ok_or_else(|| {
                    format!(
                        "must be one of {}",
                        $name::ALL.iter().map(|m| format!("{:?}", m.as_str())).collect::<Vec<_>>().join(", ")
                    )
                })
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}

mode! {
    /// `sam3.seam`: how the panorama's left/right border is handled.
    Seam {
        /// A second pass on the panorama rolled by half its width, merged with the first.
        Roll = "roll",
        /// No seam handling.
        None = "none",
    }
}

mode! {
    /// `panst3r.regions`: what one crop region is.
    RegionMode {
        /// One region per class present in the crop (the paper).
        Class = "class",
        /// One region per 8-connected component of each class.
        Components = "components",
    }
}

mode! {
    /// `match.affinity`: what SAM3 masks are matched against.
    Affinity {
        /// Regions merged across crops (the paper).
        Merged = "merged",
        /// Each crop region inside its own footprint, unmerged.
        PerCrop = "per-crop",
    }
}

mode! {
    /// `verify.unparsed`: what happens to a mask whose reply has no verdict.
    Unparsed {
        /// Keep the mask (flagged in the audit).
        Keep = "keep",
        /// Drop it.
        Remove = "remove",
    }
}

mode! {
    /// `consensus.on_disagreement`: what a labelled mask becomes when the other panoramas
    /// disagree with its label.
    OnDisagreement {
        /// Keep the label; the mask is flagged in `consensus.json` and the audit.
        Flag = "flag",
        /// Take the class the other panoramas agree on (`relabel`, `relabel_views`), else flag.
        Relabel = "relabel",
    }
}

mode! {
    /// `verify.image_format`: how the crop is encoded in the request.
    ImageFormat {
        /// JPEG, quality 92.
        Jpeg = "jpeg",
        /// PNG (lossless; larger).
        Png = "png",
    }
}

mode! {
    /// `verify.server`: the VLM server's profile (its follow-up constraint, thinking switch,
    /// model names); `auto` reads it from `/models`.
    Server {
        /// From `GET /models` (`owned_by`, Ollama's `/api/version`).
        Auto = "auto",
        /// vLLM.
        Vllm = "vllm",
        /// SGLang.
        Sglang = "sglang",
        /// llama.cpp's llama-server.
        Llamacpp = "llamacpp",
        /// Ollama's `/v1`.
        Ollama = "ollama",
        /// Any other OpenAI-compatible server.
        Openai = "openai",
    }
}

mode! {
    /// `verify.answer`: how the verifier's first reply is written.
    AnswerMode {
        /// Free text, the paper's: the parser reads the verdict, the follow-up asks when it
        /// cannot.
        Free = "free",
        /// A JSON object `{"reasoning": …, "answer": "Correct" | "Incorrect"}` the server is
        /// constrained to, with each server's own mechanism.
        Schema = "schema",
    }
}

mode! {
    /// `verify.sampling`: a named sampling preset.
    SamplingPreset {
        /// `verify.temperature` and `verify.top_p` as configured (0 and 1: greedy).
        Greedy = "greedy",
        /// The Qwen3-VL model card's Instruct values: temperature 0.7, top_p 0.8, top_k 20,
        /// presence_penalty 1.5.
        Qwen3VlInstruct = "qwen3-vl-instruct",
        /// The Qwen3-VL model card's Thinking values: temperature 0.6, top_p 0.95, top_k 20,
        /// at least 8192 completion tokens.
        Qwen3VlThinking = "qwen3-vl-thinking",
    }
}

mode! {
    /// `verify.on_incorrect`: what happens to a mask judged Incorrect.
    OnIncorrect {
        /// Drop it (the paper).
        Remove = "remove",
        /// Ask which of its candidate classes it is (or none of them) and take the answer;
        /// "none of these" drops it.
        Relabel = "relabel",
    }
}

mode! {
    /// `runtime.providers`: ONNX Runtime execution providers.
    Provider {
        /// The CPU provider.
        Cpu = "cpu",
        /// CUDA.
        Cuda = "cuda",
        /// TensorRT.
        TensorRt = "tensorrt",
    }
}

mode! {
    /// `export.format`: the label encoding.
    ExportFormat {
        /// uint8 class ids, 255 = ignore.
        Semantic = "semantic",
        /// RGB, id = instance·256 + class (PanSt3R's training encoding).
        Panoptic = "panoptic",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_read_and_write_their_words_and_name_the_alternatives() {
        assert_eq!("per-crop".parse::<Affinity>(), Ok(Affinity::PerCrop));
        assert_eq!(Affinity::PerCrop.to_string(), "per-crop");
        assert_eq!(serde_json::to_string(&Seam::Roll).unwrap(), "\"roll\"");
        let err = "rol".parse::<Seam>().unwrap_err();
        assert_eq!(err, "must be one of \"roll\", \"none\"");
        let back: Provider = serde_json::from_str("\"tensorrt\"").unwrap();
        assert_eq!(back, Provider::TensorRt);
    }
}
