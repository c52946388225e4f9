//! A column table in one Parquet file: the only shape of Parquet the LeRobot v3 layout needs
//! (docs/lerobot.md §2). Every column is non-null; a vector feature of width `n` is a Parquet
//! `LIST` of `n` required elements per row (the layout pyarrow and Hugging Face `datasets` write
//! for a fixed-length `Sequence`, and read back as one).
//!
//! Written and read with the `parquet` crate's low-level column API (no Arrow), Snappy-compressed.
//! The reader accepts what the writer writes and refuses, naming the file and the column,
//! anything else (a nullable value, a nested list, a type this module has no [`Values`] for, rows
//! of different widths).

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use parquet::basic::{Compression, ConvertedType, Repetition, Type as Physical};
use parquet::column::reader::{ColumnReader, get_typed_column_reader};
use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DataType, FloatType, Int64Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnDescriptor, Type};

/// One column's values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// `width` floats a row (`width == 1`: a scalar column).
    F32 {
        /// Values per row.
        width: usize,
        /// `rows × width` values.
        data: Vec<f32>,
    },
    /// `width` 64-bit integers a row.
    I64 {
        /// Values per row.
        width: usize,
        /// `rows × width` values.
        data: Vec<i64>,
    },
    /// One flag a row.
    Bool(Vec<bool>),
    /// One UTF-8 string a row.
    Str(Vec<String>),
    /// A list of strings a row (any length).
    StrList(Vec<Vec<String>>),
}

impl Values {
    /// Rows held.
    pub fn rows(&self) -> usize {
        match self {
            Values::F32 { width, data } => data.len() / (*width).max(1),
            Values::I64 { width, data } => data.len() / (*width).max(1),
            Values::Bool(v) => v.len(),
            Values::Str(v) => v.len(),
            Values::StrList(v) => v.len(),
        }
    }
}

/// A named column.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Column name (may contain `.` and `/`, as LeRobot's names do).
    pub name: String,
    /// Its values.
    pub values: Values,
}

impl Column {
    /// A column.
    pub fn new(name: &str, values: Values) -> Column {
        Column {
            name: name.to_owned(),
            values,
        }
    }
}

/// Columns of equal row count, and the file's key-value metadata.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// The columns, in file order.
    pub columns: Vec<Column>,
    /// File-level key-value metadata (`pandas` for a data frame's index, for instance).
    pub metadata: Vec<(String, String)>,
    /// Columns of the file [`read`] left out, with why (written tables: none).
    pub skipped: Vec<(String, String)>,
}

impl Table {
    /// Rows (0 for no columns).
    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, |c| c.values.rows())
    }

    /// Refuses columns of different row counts, naming `file` and the first odd column.
    fn check_rows(&self, file: &Path) -> Result<()> {
        let rows = self.rows();
        match self.columns.iter().find(|c| c.values.rows() != rows) {
            Some(c) => bail!(
                "{}: column `{}` has {} rows, the first column {rows}",
                file.display(),
                c.name,
                c.values.rows()
            ),
            None => Ok(()),
        }
    }

    /// The column `name`, or an error naming it and `file`.
    pub fn column(&self, name: &str, file: &Path) -> Result<&Values> {
        if let Some(c) = self.columns.iter().find(|c| c.name == name) {
            return Ok(&c.values);
        }
        match self.skipped.iter().find(|(n, _)| n == name) {
            Some((_, why)) => bail!(
                "{}: column `{name}` is {why}, which torl does not read",
                file.display()
            ),
            None => bail!("{}: no column `{name}`", file.display()),
        }
    }
}

fn list_of(name: &str, element: Physical, string: bool) -> Result<Type> {
    let mut e =
        Type::primitive_type_builder("element", element).with_repetition(Repetition::REQUIRED);
    if string {
        e = e.with_converted_type(ConvertedType::UTF8);
    }
    let list = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![Arc::new(e.build()?)])
        .build()?;
    Ok(Type::group_type_builder(name)
        .with_repetition(Repetition::REQUIRED)
        .with_converted_type(ConvertedType::LIST)
        .with_fields(vec![Arc::new(list)])
        .build()?)
}

fn scalar(name: &str, physical: Physical, string: bool) -> Result<Type> {
    let mut t = Type::primitive_type_builder(name, physical).with_repetition(Repetition::REQUIRED);
    if string {
        t = t.with_converted_type(ConvertedType::UTF8);
    }
    Ok(t.build()?)
}

fn field(c: &Column) -> Result<Type> {
    match &c.values {
        Values::F32 { width: 1, .. } => scalar(&c.name, Physical::FLOAT, false),
        Values::F32 { .. } => list_of(&c.name, Physical::FLOAT, false),
        Values::I64 { width: 1, .. } => scalar(&c.name, Physical::INT64, false),
        Values::I64 { .. } => list_of(&c.name, Physical::INT64, false),
        Values::Bool(_) => scalar(&c.name, Physical::BOOLEAN, false),
        Values::Str(_) => scalar(&c.name, Physical::BYTE_ARRAY, true),
        Values::StrList(_) => list_of(&c.name, Physical::BYTE_ARRAY, true),
    }
}

/// Repetition levels of `rows` lists of `width` elements: 0 opens a row, 1 continues it.
fn fixed_levels(rows: usize, width: usize) -> Vec<i16> {
    (0..rows * width)
        .map(|i| i16::from(!i.is_multiple_of(width)))
        .collect()
}

/// Writes `table` to `path` (a new file; the caller renames a finished directory into place).
pub fn write(path: &Path, table: &Table) -> Result<()> {
    table.check_rows(path)?;
    let rows = table.rows();
    let fields = table
        .columns
        .iter()
        .map(|c| field(c).map(Arc::new))
        .collect::<Result<Vec<_>>>()?;
    let schema = Arc::new(
        Type::group_type_builder("schema")
            .with_fields(fields)
            .build()?,
    );
    let metadata = table
        .metadata
        .iter()
        .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
        .collect();
    let props = Arc::new(
        WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(metadata))
            .set_created_by(format!("torl {}", env!("CARGO_PKG_VERSION")))
            .build(),
    );
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut writer = SerializedFileWriter::new(file, schema, props)
        .with_context(|| format!("{}: cannot start the Parquet file", path.display()))?;
    let mut group = writer.next_row_group()?;
    for c in &table.columns {
        let mut col = group.next_column()?.ok_or_else(|| {
            anyhow!(
                "{}: schema has fewer columns than the table",
                path.display()
            )
        })?;
        match &c.values {
            Values::F32 { width, data } => {
                let w = col.typed::<FloatType>();
                if *width == 1 {
                    w.write_batch(data, None, None)?;
                } else {
                    let def = vec![1i16; data.len()];
                    w.write_batch(data, Some(&def), Some(&fixed_levels(rows, *width)))?;
                }
            }
            Values::I64 { width, data } => {
                let w = col.typed::<Int64Type>();
                if *width == 1 {
                    w.write_batch(data, None, None)?;
                } else {
                    let def = vec![1i16; data.len()];
                    w.write_batch(data, Some(&def), Some(&fixed_levels(rows, *width)))?;
                }
            }
            Values::Bool(v) => {
                col.typed::<BoolType>().write_batch(v, None, None)?;
            }
            Values::Str(v) => {
                let bytes: Vec<ByteArray> = v.iter().map(|s| ByteArray::from(s.as_str())).collect();
                col.typed::<ByteArrayType>()
                    .write_batch(&bytes, None, None)?;
            }
            Values::StrList(v) => {
                // An empty list is one level at definition 0 and no value.
                let (mut bytes, mut def, mut rep) = (Vec::new(), Vec::new(), Vec::new());
                for row in v {
                    if row.is_empty() {
                        def.push(0);
                        rep.push(0);
                    }
                    for (i, s) in row.iter().enumerate() {
                        bytes.push(ByteArray::from(s.as_str()));
                        def.push(1);
                        rep.push(i16::from(i > 0));
                    }
                }
                col.typed::<ByteArrayType>()
                    .write_batch(&bytes, Some(&def), Some(&rep))?;
            }
        }
        col.close()?;
    }
    group.close()?;
    writer
        .close()
        .with_context(|| format!("{}: cannot finish the Parquet file", path.display()))?;
    Ok(())
}

/// A column chunk as read: values, definition levels, repetition levels.
type Chunk<V> = (Vec<V>, Vec<i16>, Vec<i16>);

/// Values and levels of one column chunk of `rows` records (refused if it holds fewer).
fn read_chunk<T: DataType>(reader: ColumnReader, rows: usize) -> Result<Chunk<T::T>> {
    let mut r = get_typed_column_reader::<T>(reader);
    let (mut values, mut def, mut rep) = (Vec::new(), Vec::new(), Vec::new());
    let mut done = 0;
    while done < rows {
        let (records, _, _) =
            r.read_records(rows - done, Some(&mut def), Some(&mut rep), &mut values)?;
        if records == 0 {
            break;
        }
        done += records;
    }
    if done != rows {
        bail!("{done} records where the row group has {rows}");
    }
    Ok((values, def, rep))
}

/// The fixed width of a list column from its repetition levels, or an error.
fn width_of(rep: &[i16], rows: usize) -> Result<usize> {
    if rep.is_empty() {
        return Ok(1);
    }
    let starts = rep.iter().filter(|&&r| r == 0).count();
    if starts != rows || rows == 0 || !rep.len().is_multiple_of(rows) {
        bail!(
            "rows of different lengths ({} values in {rows} rows)",
            rep.len()
        );
    }
    let width = rep.len() / rows;
    if fixed_levels(rows, width) != rep {
        bail!("rows of different lengths");
    }
    Ok(width)
}

/// How a column's leaf sits in the file's schema: a scalar or a list of scalars, each optional
/// or required (pyarrow writes optional ones; torl required ones). `None`: nested deeper.
fn leaf(d: &ColumnDescriptor) -> Option<bool> {
    match (d.max_rep_level(), d.max_def_level()) {
        (0, 0 | 1) => Some(false),
        (1, 1..=3) => Some(true),
        _ => None,
    }
}

/// Refuses a null value (or an empty list in a column of fixed-width vectors).
fn no_nulls(def: &[i16], max_def: i16) -> Result<()> {
    match def.iter().position(|d| *d != max_def) {
        Some(i) => bail!("a null or empty value at level {i}"),
        None => Ok(()),
    }
}

/// Values and repetition levels of a chunk with no null value.
fn dense<T: DataType>(
    chunk: ColumnReader,
    rows: usize,
    max_def: i16,
) -> Result<(Vec<T::T>, Vec<i16>)> {
    let (v, def, rep) = read_chunk::<T>(chunk, rows)?;
    no_nulls(&def, max_def)?;
    Ok((v, rep))
}

/// One column chunk of `rows` records, read as [`Values`].
fn read_values(
    chunk: ColumnReader,
    d: &ColumnDescriptor,
    list: bool,
    rows: usize,
) -> Result<Values> {
    let max_def = d.max_def_level();
    Ok(match (d.physical_type(), list) {
        (Physical::FLOAT, _) => {
            let (v, rep) = dense::<FloatType>(chunk, rows, max_def)?;
            Values::F32 {
                width: width_of(&rep, rows)?,
                data: v,
            }
        }
        (Physical::INT64, _) => {
            let (v, rep) = dense::<Int64Type>(chunk, rows, max_def)?;
            Values::I64 {
                width: width_of(&rep, rows)?,
                data: v,
            }
        }
        (Physical::BOOLEAN, false) => Values::Bool(dense::<BoolType>(chunk, rows, max_def)?.0),
        (Physical::BYTE_ARRAY, false) => {
            Values::Str(strings(&dense::<ByteArrayType>(chunk, rows, max_def)?.0)?)
        }
        (Physical::BYTE_ARRAY, true) => {
            let (v, def, rep) = read_chunk::<ByteArrayType>(chunk, rows)?;
            let mut all = strings(&v)?.into_iter();
            let mut lists: Vec<Vec<String>> = Vec::new();
            for (d, r) in def.iter().zip(&rep) {
                if *r == 0 {
                    lists.push(Vec::new());
                }
                // Below the maximum level: an empty (or null) list, or a null element.
                if *d == max_def
                    && let (Some(l), Some(s)) = (lists.last_mut(), all.next())
                {
                    l.push(s);
                }
            }
            Values::StrList(lists)
        }
        (t, _) => bail!("Parquet type {t:?} is not one torl reads"),
    })
}

/// Reads every row group of the Parquet file `path` into one table. Columns of a type or
/// nesting torl has no [`Values`] for (LeRobot's float64 per-episode stats, images) are left out
/// and listed in [`Table::skipped`]; a null value in a column torl reads is an error.
pub fn read(path: &Path) -> Result<Table> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let reader = SerializedFileReader::new(file)
        .with_context(|| format!("{}: not a Parquet file", path.display()))?;
    let meta = reader.metadata();
    let schema = meta.file_metadata().schema_descr();
    let metadata = meta
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                .collect()
        })
        .unwrap_or_default();
    let mut table = Table {
        metadata,
        ..Table::default()
    };
    for (i, d) in schema.columns().iter().enumerate() {
        // A list's leaf is `name.list.element`: the column is named by its top-level field.
        let name = d.path().parts().first().cloned().unwrap_or_default();
        let supported = matches!(
            (d.physical_type(), leaf(d)),
            (Physical::FLOAT | Physical::INT64, Some(_))
                | (Physical::BOOLEAN, Some(false))
                | (Physical::BYTE_ARRAY, Some(_))
        );
        if !supported || table.columns.iter().any(|c| c.name == name) {
            table.skipped.push((
                name,
                format!(
                    "{:?} at nesting depth {}",
                    d.physical_type(),
                    d.max_rep_level()
                ),
            ));
            continue;
        }
        let list = leaf(d).unwrap_or(false);
        let read_all = || -> Result<Values> {
            let mut values: Option<Values> = None;
            for g in 0..reader.num_row_groups() {
                let group = reader.get_row_group(g)?;
                let rows = group.metadata().num_rows() as usize;
                let part = read_values(group.get_column_reader(i)?, d, list, rows)?;
                values = Some(match values {
                    None => part,
                    Some(acc) => append(acc, part)?,
                });
            }
            Ok(values.unwrap_or(Values::F32 {
                width: 1,
                data: Vec::new(),
            }))
        };
        let values = read_all().with_context(|| format!("{}: column `{name}`", path.display()))?;
        table.columns.push(Column { name, values });
    }
    table.check_rows(path)?;
    Ok(table)
}

fn strings(v: &[ByteArray]) -> Result<Vec<String>> {
    v.iter()
        .map(|b| b.as_utf8().map(str::to_owned).map_err(|e| anyhow!("{e}")))
        .collect()
}

fn append(acc: Values, part: Values) -> Result<Values> {
    Ok(match (acc, part) {
        (Values::F32 { width, mut data }, Values::F32 { width: w, data: d }) if w == width => {
            data.extend(d);
            Values::F32 { width, data }
        }
        (Values::I64 { width, mut data }, Values::I64 { width: w, data: d }) if w == width => {
            data.extend(d);
            Values::I64 { width, data }
        }
        (Values::Bool(mut a), Values::Bool(b)) => {
            a.extend(b);
            Values::Bool(a)
        }
        (Values::Str(mut a), Values::Str(b)) => {
            a.extend(b);
            Values::Str(a)
        }
        (Values::StrList(mut a), Values::StrList(b)) => {
            a.extend(b);
            Values::StrList(a)
        }
        _ => bail!("the width changes between row groups"),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Every kind of column comes back as it was written, strings lists with an empty one included.
    #[test]
    fn a_written_table_reads_back_identically() {
        let dir = std::env::temp_dir().join(format!("torl-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.parquet");
        let table = Table {
            columns: vec![
                Column::new(
                    "a.scalar",
                    Values::F32 {
                        width: 1,
                        data: vec![1.5, -2.0, 3.25],
                    },
                ),
                Column::new(
                    "observation.wrench",
                    Values::F32 {
                        width: 2,
                        data: vec![0.0, 1.0, 2.0, 3.0, f32::MIN_POSITIVE, -0.0],
                    },
                ),
                Column::new(
                    "index",
                    Values::I64 {
                        width: 1,
                        data: vec![7, 8, 9],
                    },
                ),
                Column::new(
                    "pair",
                    Values::I64 {
                        width: 2,
                        data: vec![1, 2, 3, 4, 5, 6],
                    },
                ),
                Column::new("next.done", Values::Bool(vec![false, false, true])),
                Column::new(
                    "task",
                    Values::Str(vec!["a".into(), "é".into(), String::new()]),
                ),
                Column::new(
                    "tasks",
                    Values::StrList(vec![vec!["x".into(), "y".into()], vec![], vec!["z".into()]]),
                ),
            ],
            metadata: vec![("k".into(), "{\"v\": 1}".into())],
            skipped: Vec::new(),
        };
        write(&path, &table).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.columns, table.columns);
        assert_eq!(back.metadata, table.metadata);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
