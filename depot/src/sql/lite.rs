//! [`Value`]s and rows on SQLite (rusqlite).

use rusqlite::types::{ToSqlOutput, ValueRef};
use rusqlite::{ToSql, Transaction, params_from_iter};

use super::{Row, SqlError, Value};

impl ToSql for Value {
    fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
        Ok(ToSqlOutput::Borrowed(match self {
            Value::Null => ValueRef::Null,
            Value::Int(i) => ValueRef::Integer(*i),
            Value::Real(f) => ValueRef::Real(*f),
            Value::Text(s) => ValueRef::Text(s.as_bytes()),
            Value::Blob(b) => ValueRef::Blob(b),
        }))
    }
}

fn value(v: ValueRef<'_>) -> Value {
    match v {
        ValueRef::Null => Value::Null,
        ValueRef::Integer(i) => Value::Int(i),
        ValueRef::Real(f) => Value::Real(f),
        ValueRef::Text(t) => Value::Text(String::from_utf8_lossy(t).into_owned()),
        ValueRef::Blob(b) => Value::Blob(b.to_vec()),
    }
}

pub(super) fn exec(t: &Transaction<'_>, sql: &str, args: &[Value]) -> Result<u64, SqlError> {
    let n = t.prepare_cached(sql)?.execute(params_from_iter(args))?;
    Ok(n as u64)
}

pub(super) fn query(t: &Transaction<'_>, sql: &str, args: &[Value]) -> Result<Vec<Row>, SqlError> {
    let mut st = t.prepare_cached(sql)?;
    let n = st.column_count();
    let mut rows = st.query(params_from_iter(args))?;
    let mut out = Vec::new();
    while let Some(r) = rows.next()? {
        let mut row = Vec::with_capacity(n);
        for i in 0..n {
            row.push(value(r.get_ref(i)?));
        }
        out.push(Row(row));
    }
    Ok(out)
}

/// Busy and locked outlast the busy timeout only under a long writer;
/// an I/O error may be a full disk that is freed. Both are worth a retry.
pub(super) fn is_transient(e: &rusqlite::Error) -> bool {
    use rusqlite::ffi::ErrorCode::*;
    matches!(
        e.sqlite_error_code(),
        Some(DatabaseBusy | DatabaseLocked | SystemIoFailure | DiskFull | CannotOpen)
    )
}
