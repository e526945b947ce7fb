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

/// The message's own fault: a constraint, a value of the wrong type or
/// out of range, too big a value. Busy, locked, I/O, full, read-only or
/// damaged is the store's, and the message waits for it.
pub(super) fn is_message_fault(e: &rusqlite::Error) -> bool {
    use rusqlite::ffi::ErrorCode::*;
    match e {
        rusqlite::Error::SqliteFailure(f, _) => {
            matches!(
                f.code,
                ConstraintViolation | TypeMismatch | TooBig | ParameterOutOfRange
            )
        }
        rusqlite::Error::FromSqlConversionFailure(..)
        | rusqlite::Error::IntegralValueOutOfRange(..)
        | rusqlite::Error::InvalidColumnType(..)
        | rusqlite::Error::ToSqlConversionFailure(_) => true,
        _ => false,
    }
}
