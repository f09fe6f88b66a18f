use thiserror::Error;

/// Everything that can be wrong with bytes or text from the other end.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum RtdeError {
    #[error("package size {size} is smaller than its 3-byte header")]
    SizeTooSmall { size: usize },
    #[error("package of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge { size: usize, limit: usize },
    #[error("unknown package type 0x{kind:02x}")]
    UnknownType { kind: u8 },
    #[error("package '{kind}' truncated: needs {needed} bytes, has {got}")]
    Truncated { kind: char, needed: usize, got: usize },
    #[error("package '{kind}' has {extra} unexpected trailing bytes")]
    TrailingBytes { kind: char, extra: usize },
    #[error("package '{kind}' text is not UTF-8")]
    NotUtf8 { kind: char },
    #[error("text of {len} bytes does not fit a u8 length")]
    TextTooLong { len: usize },
    #[error("unknown data type name '{0}'")]
    UnknownDataType(String),
    #[error("value {got} does not match the recipe's type {want}")]
    TypeMismatch { want: &'static str, got: &'static str },
    #[error("data package for recipe {got}, expected recipe {want}")]
    WrongRecipe { want: u8, got: u8 },
    #[error("data package has {got} values, recipe has {want}")]
    WrongValueCount { want: usize, got: usize },
    #[error("recipe setup refused: {0}")]
    SetupRefused(String),
    #[error("invalid output frequency {0} Hz")]
    InvalidFrequency(f64),
    #[error("recipe of {0} bytes does not fit one package")]
    RecipeTooLarge(usize),
    #[error("empty recipe")]
    EmptyRecipe,
    #[error("dashboard reply not understood: '{0}'")]
    BadDashboardReply(String),
}
