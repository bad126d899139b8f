//! Parquet files at the Arrow level (polars' own `polars-arrow` + `polars-parquet`), with the
//! exact column types that Hugging Face `datasets` builds from a LeRobot `info.json`
//! (lerobot 0.4.4 `get_hf_features_from_features`):
//!
//! | feature                  | Arrow type (the file's `ARROW:schema`)          |
//! |--------------------------|-------------------------------------------------|
//! | scalar (`shape [1]`)     | `int64` / `float32`                             |
//! | vector (`shape [n]`)     | `fixed_size_list<item: float>[n]`               |
//! | `image`                  | `struct<bytes: binary, path: string>` (PNG)     |
//! | task strings             | `string` (utf8), `list<item: string>`           |
//!
//! Plain `binary`/`utf8`/`list` rather than polars' default view types, so that any pyarrow reads
//! them. polars-parquet only encodes the 64-bit-offset variants (`large_*`), which are the same
//! bytes in a parquet file; the type a reader sees comes from the `ARROW:schema` footer entry,
//! which we therefore serialise ourselves with the plain types, as pyarrow would. That entry also
//! carries the schema metadata (pandas' `pandas` entry for `tasks.parquet`): pyarrow takes the
//! schema metadata from `ARROW:schema`, ignoring the footer's own copy (data_scope.md §2).
//!
//! Reading accepts what pyarrow/`datasets` write for the same features too (`list` instead of
//! `fixed_size_list`, `float64` vectors, view or large string/binary types).

use super::{DataError, Result};
use polars_arrow::array::{
    Array, BinaryArray, BinaryViewArray, FixedSizeListArray, ListArray, PrimitiveArray, StructArray, Utf8Array,
    Utf8ViewArray,
};
use polars_arrow::datatypes::Metadata;
use polars_arrow::datatypes::{ArrowDataType, ArrowSchema, Field};
use polars_arrow::offset::Offsets;
use polars_arrow::record_batch::RecordBatchT;
use polars_parquet::read::{BasicDecompressor, PageReader};
use polars_parquet::write::{
    CompressionOptions, FileWriter, KeyValue, RowGroupIterator, StatisticsOptions, Version, WriteOptions,
};
use std::collections::HashMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One column to write.
pub(crate) enum Column {
    I64(Vec<i64>),
    F32(Vec<f32>),
    /// Row-major `rows x width` values.
    F32Vector {
        values: Vec<f32>,
        width: usize,
    },
    /// Encoded image files (PNG), `path` left null as lerobot's `embed_images` does.
    Image(Vec<Vec<u8>>),
    Str(Vec<String>),
    StrList(Vec<Vec<String>>),
}

impl Column {
    fn len(&self) -> usize {
        match self {
            Column::I64(v) => v.len(),
            Column::F32(v) => v.len(),
            Column::F32Vector { values, width } => values.len() / width,
            Column::Image(v) => v.len(),
            Column::Str(v) => v.len(),
            Column::StrList(v) => v.len(),
        }
    }

    fn into_array(self) -> Box<dyn Array> {
        match self {
            Column::I64(v) => PrimitiveArray::<i64>::from_vec(v).boxed(),
            Column::F32(v) => PrimitiveArray::<f32>::from_vec(v).boxed(),
            Column::F32Vector { values, width } => {
                let rows = values.len() / width;
                let dtype = fixed_size_list_f32(width);
                FixedSizeListArray::new(dtype, rows, PrimitiveArray::<f32>::from_vec(values).boxed(), None).boxed()
            }
            Column::Image(pngs) => {
                let n = pngs.len();
                let bytes = BinaryArray::<i64>::from_slice(&pngs).boxed();
                let path = Utf8Array::<i64>::new_null(ArrowDataType::LargeUtf8, n).boxed();
                StructArray::new(large(&image_struct_type()), n, vec![bytes, path], None).boxed()
            }
            Column::Str(v) => Utf8Array::<i64>::from_slice(&v).boxed(),
            Column::StrList(lists) => {
                let offsets = Offsets::<i64>::try_from_lengths(lists.iter().map(Vec::len))
                    .expect("task lists are far shorter than i64::MAX");
                let flat: Vec<&String> = lists.iter().flatten().collect();
                let values = Utf8Array::<i64>::from_slice(&flat).boxed();
                ListArray::<i64>::new(large(&list_utf8_type()), offsets.into(), values, None).boxed()
            }
        }
    }
}

fn item_field(dtype: ArrowDataType) -> Box<Field> {
    Box::new(Field::new("item".into(), dtype, true))
}

fn fixed_size_list_f32(width: usize) -> ArrowDataType {
    ArrowDataType::FixedSizeList(item_field(ArrowDataType::Float32), width)
}

fn list_utf8_type() -> ArrowDataType {
    ArrowDataType::List(item_field(ArrowDataType::Utf8))
}

/// `datasets.Image()`'s storage type.
fn image_struct_type() -> ArrowDataType {
    ArrowDataType::Struct(vec![
        Field::new("bytes".into(), ArrowDataType::Binary, true),
        Field::new("path".into(), ArrowDataType::Utf8, true),
    ])
}

/// The 64-bit-offset twin of a plain type (what polars-parquet can encode), recursively.
fn large(dtype: &ArrowDataType) -> ArrowDataType {
    use ArrowDataType as D;
    let field = |f: &Field| Field::new(f.name.clone(), large(&f.dtype), f.is_nullable);
    match dtype {
        D::Binary => D::LargeBinary,
        D::Utf8 => D::LargeUtf8,
        D::List(f) => D::LargeList(Box::new(field(f))),
        D::FixedSizeList(f, n) => D::FixedSizeList(Box::new(field(f)), *n),
        D::Struct(fields) => D::Struct(fields.iter().map(field).collect()),
        other => other.clone(),
    }
}

/// The plain type a reader should see for a written (large) type: the inverse of [`large`].
fn plain(dtype: &ArrowDataType) -> ArrowDataType {
    use ArrowDataType as D;
    let field = |f: &Field| Field::new(f.name.clone(), plain(&f.dtype), f.is_nullable);
    match dtype {
        D::LargeBinary => D::Binary,
        D::LargeUtf8 => D::Utf8,
        D::LargeList(f) => D::List(Box::new(field(f))),
        D::FixedSizeList(f, n) => D::FixedSizeList(Box::new(field(f)), *n),
        D::Struct(fields) => D::Struct(fields.iter().map(field).collect()),
        other => other.clone(),
    }
}

/// The IPC schema message (with the schema's metadata) behind its continuation marker and length
/// prefix: the legacy framing pyarrow and polars use for the `ARROW:schema` footer entry.
fn framed_schema_message(schema: &ArrowSchema) -> Vec<u8> {
    use polars_arrow::io::ipc::write::{default_ipc_fields, schema_to_bytes};
    let message = schema_to_bytes(schema, &default_ipc_fields(schema.iter_values()), None);
    let mut framed = Vec::with_capacity(message.len() + 8);
    framed.extend_from_slice(&[0xff; 4]);
    framed.extend_from_slice(&(message.len() as u32).to_le_bytes());
    framed.extend_from_slice(&message);
    framed
}

/// Standard base64 with padding (RFC 4648 §4).
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Writes `columns` (all of one length) as one snappy-compressed row group. `metadata` becomes
/// the Arrow schema's metadata (and, as pyarrow does, plain footer entries too).
pub(crate) fn write_parquet(path: &Path, columns: Vec<(String, Column)>, metadata: &[(&str, String)]) -> Result<()> {
    let err = |message: String| DataError::Parquet { path: path.to_path_buf(), message };
    let rows = columns.first().map_or(0, |(_, c)| c.len());
    if let Some((name, c)) = columns.iter().find(|(_, c)| c.len() != rows) {
        return Err(err(format!("column {name:?} has {} rows, the first column {rows}", c.len())));
    }
    let mut schema = ArrowSchema::with_capacity(columns.len());
    let mut declared = ArrowSchema::with_capacity(columns.len());
    let mut arrays = Vec::with_capacity(columns.len());
    for (name, column) in columns {
        let array = column.into_array();
        schema.insert(name.as_str().into(), Field::new(name.as_str().into(), array.dtype().clone(), true));
        declared.insert(name.as_str().into(), Field::new(name.as_str().into(), plain(array.dtype()), true));
        arrays.push(array);
    }
    let schema_metadata: Metadata = metadata.iter().map(|(k, v)| ((*k).into(), v.as_str().into())).collect();
    *declared.metadata_mut() = schema_metadata;
    let schema = Arc::new(schema);
    let options = WriteOptions {
        statistics: StatisticsOptions::default(),
        version: Version::V1,
        compression: CompressionOptions::Snappy,
        data_page_size: None,
    };
    let encodings = polars::io::parquet::write::get_encodings(&schema);
    let batch = RecordBatchT::try_new(rows, schema.clone(), arrays).map_err(|e| err(e.to_string()))?;
    let groups = RowGroupIterator::try_new(std::iter::once(Ok(batch)), &schema, options, encodings)
        .map_err(|e| err(e.to_string()))?;
    let file = std::fs::File::create(path).map_err(|e| DataError::io(path, e))?;
    let mut writer = FileWriter::try_new(std::io::BufWriter::new(file), (*schema).clone(), options)
        .map_err(|e| err(e.to_string()))?;
    for group in groups {
        writer.write(rows as u64, group.map_err(|e| err(e.to_string()))?).map_err(|e| err(e.to_string()))?;
    }
    let mut footer =
        vec![KeyValue { key: "ARROW:schema".into(), value: Some(base64(&framed_schema_message(&declared))) }];
    footer.extend(metadata.iter().map(|(k, v)| KeyValue { key: (*k).into(), value: Some(v.clone()) }));
    writer.end(Some(footer)).map_err(|e| err(e.to_string()))?;
    let file = writer.into_inner().into_inner().map_err(|e| DataError::io(path, e.into_error()))?;
    file.sync_all().map_err(|e| DataError::io(path, e))
}

/// A parquet file read into Arrow arrays: per column, one array per row group.
pub(crate) struct Table {
    pub path: PathBuf,
    pub rows: usize,
    columns: HashMap<String, (ArrowDataType, Vec<Box<dyn Array>>)>,
}

/// Reads the named columns (all of them when `wanted` is `None`).
pub(crate) fn read_parquet(path: &Path, wanted: Option<&[&str]>) -> Result<Table> {
    let err = |message: String| DataError::Parquet { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let metadata = polars_parquet::read::read_metadata(&mut Cursor::new(&bytes)).map_err(|e| err(e.to_string()))?;
    let schema = polars_parquet::read::infer_schema(&metadata).map_err(|e| err(e.to_string()))?;
    let mut columns = HashMap::new();
    for field in schema.iter_values() {
        if wanted.is_some_and(|w| !w.contains(&field.name.as_str())) {
            continue;
        }
        let mut chunks = Vec::new();
        for group in &metadata.row_groups {
            let metas: Vec<_> = group
                .columns_under_root_iter(&field.name)
                .ok_or_else(|| err(format!("row group has no column {:?}", field.name)))?
                .collect();
            let mut decompressors = Vec::with_capacity(metas.len());
            let mut types = Vec::with_capacity(metas.len());
            for meta in metas {
                let range = meta.byte_range();
                let chunk = bytes
                    .get(range.start as usize..range.end as usize)
                    .ok_or_else(|| err(format!("column {:?} lies outside the file", field.name)))?
                    .to_vec();
                let pages = PageReader::new(Cursor::new(chunk.into()), meta, vec![], usize::MAX);
                decompressors.push(BasicDecompressor::new(pages, vec![]));
                types.push(&meta.descriptor().descriptor.primitive_type);
            }
            let (arrays, _) = polars_parquet::read::column_iter_to_arrays(decompressors, types, field.clone(), None)
                .map_err(|e| err(format!("column {:?}: {e}", field.name)))?;
            chunks.extend(arrays);
        }
        columns.insert(field.name.to_string(), (field.dtype.clone(), chunks));
    }
    Ok(Table { path: path.to_path_buf(), rows: metadata.num_rows, columns })
}

impl Table {
    pub fn has(&self, name: &str) -> bool {
        self.columns.contains_key(name)
    }

    /// The footer's key-value pairs are not kept; callers that need them read them separately.
    fn chunks(&self, name: &str) -> Result<&[Box<dyn Array>]> {
        self.columns.get(name).map(|(_, c)| c.as_slice()).ok_or_else(|| DataError::MissingFeature {
            path: self.path.clone(),
            feature: name.into(),
            expected: "a column".into(),
        })
    }

    fn bad_type(&self, name: &str, array: &dyn Array, expected: &str) -> DataError {
        DataError::mismatch(&self.path, name, format!("{:?}", array.dtype()), expected)
    }

    fn no_nulls(&self, name: &str, array: &dyn Array) -> Result<()> {
        if array.null_count() > 0 {
            return Err(DataError::mismatch(
                &self.path,
                name,
                format!("{} null values", array.null_count()),
                "no nulls",
            ));
        }
        Ok(())
    }

    /// An integer column (int64 or int32) as i64.
    pub fn i64s(&self, name: &str) -> Result<Vec<i64>> {
        let mut out = Vec::with_capacity(self.rows);
        for array in self.chunks(name)? {
            self.no_nulls(name, array.as_ref())?;
            if let Some(a) = array.as_any().downcast_ref::<PrimitiveArray<i64>>() {
                out.extend(a.values_iter().copied());
            } else if let Some(a) = array.as_any().downcast_ref::<PrimitiveArray<i32>>() {
                out.extend(a.values_iter().map(|&v| v as i64));
            } else {
                return Err(self.bad_type(name, array.as_ref(), "int64"));
            }
        }
        Ok(out)
    }

    /// A float column (float32, or float64 narrowed to f32).
    pub fn f32s(&self, name: &str) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(self.rows);
        for array in self.chunks(name)? {
            self.no_nulls(name, array.as_ref())?;
            extend_floats(&mut out, array.as_ref()).ok_or_else(|| self.bad_type(name, array.as_ref(), "float32"))?;
        }
        Ok(out)
    }

    /// A vector column of `width` floats per row, flattened row-major. Accepts
    /// `fixed_size_list` and (large) `list` whose every row has `width` values.
    pub fn f32_vectors(&self, name: &str, width: usize) -> Result<Vec<f32>> {
        let expected = format!("fixed_size_list<float32>[{width}]");
        let mut out = Vec::with_capacity(self.rows * width);
        for array in self.chunks(name)? {
            self.no_nulls(name, array.as_ref())?;
            let any = array.as_any();
            let values: &dyn Array = if let Some(a) = any.downcast_ref::<FixedSizeListArray>() {
                if a.size() != width {
                    return Err(DataError::mismatch(
                        &self.path,
                        name,
                        format!("shape [{}]", a.size()),
                        format!("shape [{width}]"),
                    ));
                }
                a.values().as_ref()
            } else if let Some(a) = any.downcast_ref::<ListArray<i64>>() {
                check_list_lengths(&self.path, name, a.offsets().lengths(), width)?;
                let (start, end) = (*a.offsets().first() as usize, *a.offsets().last() as usize);
                let sliced = a.values().sliced(start, end - start);
                let mut flat = Vec::new();
                extend_floats(&mut flat, sliced.as_ref())
                    .ok_or_else(|| self.bad_type(name, array.as_ref(), &expected))?;
                out.extend(flat);
                continue;
            } else if let Some(a) = any.downcast_ref::<ListArray<i32>>() {
                check_list_lengths(&self.path, name, a.offsets().lengths(), width)?;
                let (start, end) = (*a.offsets().first() as usize, *a.offsets().last() as usize);
                let sliced = a.values().sliced(start, end - start);
                let mut flat = Vec::new();
                extend_floats(&mut flat, sliced.as_ref())
                    .ok_or_else(|| self.bad_type(name, array.as_ref(), &expected))?;
                out.extend(flat);
                continue;
            } else {
                return Err(self.bad_type(name, array.as_ref(), &expected));
            };
            extend_floats(&mut out, values).ok_or_else(|| self.bad_type(name, array.as_ref(), &expected))?;
        }
        Ok(out)
    }

    /// The `bytes` field of a `datasets.Image()` column (`struct<bytes, path>`).
    pub fn image_bytes(&self, name: &str) -> Result<Vec<Vec<u8>>> {
        let expected = "struct<bytes: binary, path: string> (an `image` feature)";
        let mut out = Vec::with_capacity(self.rows);
        for array in self.chunks(name)? {
            let Some(a) = array.as_any().downcast_ref::<StructArray>() else {
                return Err(self.bad_type(name, array.as_ref(), expected));
            };
            let Some(i) = a.fields().iter().position(|f| f.name.as_str() == "bytes") else {
                return Err(self.bad_type(name, array.as_ref(), expected));
            };
            let bytes = a.values()[i].as_ref();
            self.no_nulls(&format!("{name}.bytes"), bytes)?;
            extend_binary(&mut out, bytes).ok_or_else(|| self.bad_type(name, array.as_ref(), expected))?;
        }
        Ok(out)
    }

    pub fn strings(&self, name: &str) -> Result<Vec<String>> {
        let mut out = Vec::with_capacity(self.rows);
        for array in self.chunks(name)? {
            self.no_nulls(name, array.as_ref())?;
            extend_strings(&mut out, array.as_ref()).ok_or_else(|| self.bad_type(name, array.as_ref(), "string"))?;
        }
        Ok(out)
    }

    pub fn string_lists(&self, name: &str) -> Result<Vec<Vec<String>>> {
        let mut out = Vec::with_capacity(self.rows);
        for array in self.chunks(name)? {
            self.no_nulls(name, array.as_ref())?;
            let any = array.as_any();
            let (lengths, values): (Vec<usize>, Box<dyn Array>) = if let Some(a) = any.downcast_ref::<ListArray<i64>>()
            {
                let (s, e) = (*a.offsets().first() as usize, *a.offsets().last() as usize);
                (a.offsets().lengths().collect(), a.values().sliced(s, e - s))
            } else if let Some(a) = any.downcast_ref::<ListArray<i32>>() {
                let (s, e) = (*a.offsets().first() as usize, *a.offsets().last() as usize);
                (a.offsets().lengths().collect(), a.values().sliced(s, e - s))
            } else {
                return Err(self.bad_type(name, array.as_ref(), "list<string>"));
            };
            let mut flat = Vec::new();
            extend_strings(&mut flat, values.as_ref())
                .ok_or_else(|| self.bad_type(name, array.as_ref(), "list<string>"))?;
            let mut flat = flat.into_iter();
            out.extend(lengths.into_iter().map(|n| flat.by_ref().take(n).collect()));
        }
        Ok(out)
    }
}

fn check_list_lengths(path: &Path, name: &str, mut lengths: impl Iterator<Item = usize>, width: usize) -> Result<()> {
    match lengths.find(|&n| n != width) {
        Some(n) => Err(DataError::mismatch(path, name, format!("a row of {n} values"), format!("shape [{width}]"))),
        None => Ok(()),
    }
}

fn extend_floats(out: &mut Vec<f32>, array: &dyn Array) -> Option<()> {
    if array.null_count() > 0 {
        return None;
    }
    if let Some(a) = array.as_any().downcast_ref::<PrimitiveArray<f32>>() {
        out.extend_from_slice(a.values());
    } else if let Some(a) = array.as_any().downcast_ref::<PrimitiveArray<f64>>() {
        out.extend(a.values().iter().map(|&v| v as f32));
    } else {
        return None;
    }
    Some(())
}

fn extend_binary(out: &mut Vec<Vec<u8>>, array: &dyn Array) -> Option<()> {
    let any = array.as_any();
    if let Some(a) = any.downcast_ref::<BinaryViewArray>() {
        out.extend(a.values_iter().map(<[u8]>::to_vec));
    } else if let Some(a) = any.downcast_ref::<BinaryArray<i32>>() {
        out.extend(a.values_iter().map(<[u8]>::to_vec));
    } else if let Some(a) = any.downcast_ref::<BinaryArray<i64>>() {
        out.extend(a.values_iter().map(<[u8]>::to_vec));
    } else {
        return None;
    }
    Some(())
}

fn extend_strings(out: &mut Vec<String>, array: &dyn Array) -> Option<()> {
    let any = array.as_any();
    if let Some(a) = any.downcast_ref::<Utf8ViewArray>() {
        out.extend(a.values_iter().map(str::to_string));
    } else if let Some(a) = any.downcast_ref::<Utf8Array<i32>>() {
        out.extend(a.values_iter().map(str::to_string));
    } else if let Some(a) = any.downcast_ref::<Utf8Array<i64>>() {
        out.extend(a.values_iter().map(str::to_string));
    } else {
        return None;
    }
    Some(())
}

/// The footer's key-value metadata of a parquet file (e.g. pandas' `pandas` entry).
pub(crate) fn footer_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let err = |message: String| DataError::Parquet { path: path.to_path_buf(), message };
    let mut file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let metadata = polars_parquet::read::read_metadata(&mut file).map_err(|e| err(e.to_string()))?;
    Ok(metadata.key_value_metadata.unwrap_or_default().into_iter().filter_map(|kv| Some((kv.key, kv.value?))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let columns = vec![
            ("i".to_string(), Column::I64(vec![1, -2, 3])),
            ("f".to_string(), Column::F32(vec![0.5, f32::MIN_POSITIVE, -0.0])),
            ("v".to_string(), Column::F32Vector { values: (0..6).map(|x| x as f32 / 3.0).collect(), width: 2 }),
            ("img".to_string(), Column::Image(vec![vec![1, 2], vec![], vec![255; 5]])),
            ("s".to_string(), Column::Str(vec!["a".into(), "".into(), "ünï".into()])),
            ("l".to_string(), Column::StrList(vec![vec!["x".into()], vec![], vec!["y".into(), "z".into()]])),
        ];
        write_parquet(&path, columns, &[]).unwrap();
        let t = read_parquet(&path, None).unwrap();
        assert_eq!(t.rows, 3);
        assert_eq!(t.i64s("i").unwrap(), vec![1, -2, 3]);
        let f = t.f32s("f").unwrap();
        assert_eq!(
            f.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            [0.5, f32::MIN_POSITIVE, -0.0f32].map(f32::to_bits)
        );
        assert_eq!(t.f32_vectors("v", 2).unwrap(), (0..6).map(|x| x as f32 / 3.0).collect::<Vec<_>>());
        assert!(matches!(t.f32_vectors("v", 3), Err(DataError::Mismatch { .. })));
        assert_eq!(t.image_bytes("img").unwrap(), vec![vec![1, 2], vec![], vec![255; 5]]);
        assert_eq!(t.strings("s").unwrap(), vec!["a", "", "ünï"]);
        assert_eq!(t.string_lists("l").unwrap(), vec![vec!["x"], vec![], vec!["y", "z"]]);
        assert!(matches!(t.i64s("missing"), Err(DataError::MissingFeature { .. })));
        assert!(matches!(t.i64s("s"), Err(DataError::Mismatch { .. })));
    }

    #[test]
    fn the_arrow_schema_declares_plain_types_and_carries_the_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let columns =
            vec![("img".into(), Column::Image(vec![vec![1]])), ("l".into(), Column::StrList(vec![vec!["a".into()]]))];
        write_parquet(&path, columns, &[("pandas", "{}".into())]).unwrap();
        let footer = footer_metadata(&path).unwrap();
        assert_eq!(footer.get("pandas").map(String::as_str), Some("{}"));
        assert!(footer["ARROW:schema"].starts_with("/////"), "base64 of the 0xffffffff marker");
        // What the entry encodes (before base64): plain types and the schema metadata.
        let mut declared = ArrowSchema::with_capacity(2);
        for (name, dtype) in [("img", image_struct_type()), ("l", list_utf8_type())] {
            declared.insert(name.into(), Field::new(name.into(), dtype, true));
        }
        declared.metadata_mut().insert("pandas".into(), "{}".into());
        let framed = framed_schema_message(&declared);
        assert_eq!(u32::from_le_bytes(framed[4..8].try_into().unwrap()) as usize, framed.len() - 8);
        let (schema, _, metadata) = polars_arrow::io::ipc::read::deserialize_schema(&framed[8..]).unwrap();
        assert_eq!(metadata.unwrap().get("pandas").map(|s| s.as_str()), Some("{}"));
        assert_eq!(schema.get("img").unwrap().dtype, image_struct_type());
        assert_eq!(schema.get("l").unwrap().dtype, list_utf8_type());
        assert_eq!(plain(&large(&image_struct_type())), image_struct_type());
        assert_eq!(base64(b"Man"), "TWFu");
        assert_eq!(base64(b"Ma"), "TWE=");
        assert_eq!(base64(b"M"), "TQ==");
        assert_eq!(base64(b""), "");
    }

    #[test]
    fn mismatched_column_lengths_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let columns = vec![("a".into(), Column::I64(vec![0, 1])), ("b".into(), Column::F32(vec![0.0]))];
        let e = write_parquet(&path, columns, &[]).unwrap_err();
        assert!(e.to_string().contains("\"b\" has 1 rows"), "{e}");
    }
}
