//! The retry policy as pure functions: what an answer means, how long to wait before the
//! next attempt, and `Retry-After` (seconds or an HTTP date).

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// What an HTTP answer to a chat request means for the client.
#[derive(Debug, Clone, PartialEq)]
pub enum Disposition {
    /// 2xx.
    Success,
    /// 429 or 503: the server asks to come back later. Retried without using up `retries`
    /// and without counting towards the circuit breaker, as long as the server has not been
    /// busy for longer than the breaker's wait.
    Busy,
    /// 408, 409, 500, 502, 504 and other 5xx: retried up to `retries` times; counts towards
    /// the breaker.
    Transient,
    /// 401/403: no request can succeed.
    Unauthorized,
    /// 404 naming the model: it is not served.
    ModelNotFound,
    /// 404 for the route: `base_url` is wrong (missing `/v1`?).
    WrongRoute,
    /// The server takes no images (llama-server without `--mmproj` answers 500).
    ImagesUnsupported,
    /// A 4xx because the request does not fit the server's context (vLLM: "This model's
    /// maximum context length is N tokens", "max_tokens=… cannot be greater than
    /// max_model_len", "Input length (N) exceeds model's maximum context length"; SGLang:
    /// "longer than the model's context length"; llama-server: "exceeds the available
    /// context size"). Every request is about as long (the crops are bounded), so none would
    /// fit: the run stops.
    ContextLength,
    /// Any other 4xx: this request is refused, others may succeed.
    Rejected,
}

/// Classifies a status and the error message of its body.
pub fn classify(status: u16, message: &str) -> Disposition {
    let m = message.to_lowercase();
    if (200..300).contains(&status) {
        return Disposition::Success;
    }
    let no_images = [
        "image input is not supported",
        "does not support image",
        "at most 0 image",
        "not a multimodal model",
        "images are not supported",
    ];
    if no_images.iter().any(|p| m.contains(p)) {
        return Disposition::ImagesUnsupported;
    }
    let context = [
        "maximum context length",
        "max_model_len",
        "context length",
        "context size",
        "context window",
    ];
    if (400..500).contains(&status) && context.iter().any(|p| m.contains(p)) {
        return Disposition::ContextLength;
    }
    match status {
        401 | 403 => Disposition::Unauthorized,
        404 if m.contains("model") && (m.contains("not exist") || m.contains("not found")) => {
            Disposition::ModelNotFound
        }
        404 => Disposition::WrongRoute,
        429 | 503 => Disposition::Busy,
        408 | 409 | 500..=599 => Disposition::Transient,
        _ => Disposition::Rejected,
    }
}

/// The delay before retry number `n` (1-based): `base · 2^(n-1)`, at most `max`, times a
/// jitter factor in `[0.75, 1.0]` (`unit` in `[0, 1)` picks it). A `Retry-After` wins, capped
/// at `max(max, 60 s)`.
pub fn backoff(
    n: u32,
    base: Duration,
    max: Duration,
    unit: f64,
    retry_after: Option<Duration>,
) -> Duration {
    if let Some(r) = retry_after {
        return r.min(max.max(Duration::from_secs(60)));
    }
    let exp = base.as_secs_f64() * 2f64.powi(n.saturating_sub(1).min(62) as i32);
    let jitter = 0.75 + 0.25 * unit.clamp(0.0, 1.0);
    Duration::from_secs_f64(exp.min(max.as_secs_f64()) * jitter)
}

/// `Retry-After`: delay-seconds (`120`, also `1.5`) or an HTTP date (IMF-fixdate
/// `Sun, 06 Nov 1994 08:49:37 GMT`, RFC 850 `Sunday, 06-Nov-94 08:49:37 GMT`, asctime
/// `Sun Nov  6 08:49:37 1994`), as the delay from `now`; a date in the past is zero.
pub fn retry_after(value: &str, now: SystemTime) -> Option<Duration> {
    let v = value.trim();
    if let Ok(secs) = v.parse::<f64>() {
        return (secs >= 0.0 && secs.is_finite()).then(|| Duration::from_secs_f64(secs));
    }
    let at = http_date(v)?;
    let now = now.duration_since(UNIX_EPOCH).ok()?.as_secs();
    Some(Duration::from_secs(at.saturating_sub(now)))
}

/// Seconds since the epoch of an HTTP date (RFC 9110 section 5.6.7).
pub fn http_date(s: &str) -> Option<u64> {
    let month = |m: &str| {
        ["jan", "feb", "mar", "apr", "may", "jun", "jul", "aug", "sep", "oct", "nov", "dec"]
            .iter()
            .position(|x| x.eq_ignore_ascii_case(m))
            .map(|i| i as u32 + 1)
    };
    let parts: Vec<&str> = s.split([' ', ',', '-']).filter(|p| !p.is_empty()).collect();
    let (day, mon, year, time) = match parts.as_slice() {
        // IMF-fixdate and RFC 850: weekday, day, month, year, time, GMT
        [_, d, m, y, t, "GMT"] => (d.parse().ok()?, month(m)?, y.parse::<i64>().ok()?, *t),
        // asctime: weekday, month, day, time, year
        [_, m, d, t, y] => (d.parse().ok()?, month(m)?, y.parse::<i64>().ok()?, *t),
        _ => return None,
    };
    let year = match year {
        // RFC 850's two-digit year: within 50 years of now, per RFC 9110.
        0..=69 => year + 2000,
        70..=99 => year + 1900,
        _ => year,
    };
    let hms: Vec<u64> = time.split(':').map(|p| p.parse().ok()).collect::<Option<_>>()?;
    let [h, mi, se] = hms.as_slice() else { return None };
    if !(1..=31).contains(&day) || *h > 23 || *mi > 59 || *se > 60 {
        return None;
    }
    let days = days_from_civil(year, mon, day);
    u64::try_from(days * 86_400 + (*h * 3600 + *mi * 60 + *se) as i64).ok()
}

/// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The seed as sent: every server takes `0..=2^31-1` (llama.cpp keeps a `uint32`, Ollama's
/// runner an `int`, vLLM an `int64`), so larger seeds are reduced modulo 2^31.
pub fn wire_seed(seed: u64) -> u64 {
    seed % (1 << 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: fn(u64) -> Duration = Duration::from_millis;

    #[test]
    fn backoff_doubles_from_the_base_caps_at_the_max_and_jitters_within_a_quarter() {
        let (base, max) = (MS(500), MS(8000));
        for (n, full) in
            [(1, 500), (2, 1000), (3, 2000), (4, 4000), (5, 8000), (6, 8000), (40, 8000)]
        {
            assert_eq!(backoff(n, base, max, 1.0, None), MS(full), "retry {n}");
            assert_eq!(backoff(n, base, max, 0.0, None), MS(full * 3 / 4), "retry {n}");
            let mid = backoff(n, base, max, 0.5, None);
            assert!(mid > MS(full * 3 / 4) && mid < MS(full), "retry {n}: {mid:?}");
        }
        assert_eq!(backoff(u32::MAX, base, max, 1.0, None), max, "no overflow");
    }

    #[test]
    fn retry_after_wins_and_is_capped() {
        let (base, max) = (MS(500), MS(8000));
        assert_eq!(backoff(1, base, max, 0.3, Some(MS(3000))), MS(3000));
        assert_eq!(
            backoff(1, base, max, 0.3, Some(Duration::from_secs(3600))),
            Duration::from_secs(60)
        );
        assert_eq!(
            backoff(1, base, Duration::from_secs(120), 0.3, Some(Duration::from_secs(90))),
            Duration::from_secs(90)
        );
    }

    #[test]
    fn retry_after_reads_seconds_and_http_dates() {
        let now = UNIX_EPOCH + Duration::from_secs(784_111_777); // Sun, 06 Nov 1994 08:49:37 GMT
        assert_eq!(retry_after("120", now), Some(Duration::from_secs(120)));
        assert_eq!(retry_after(" 1.5 ", now), Some(MS(1500)));
        assert_eq!(retry_after("-3", now), None);
        assert_eq!(retry_after("Sun, 06 Nov 1994 08:49:37 GMT", now), Some(Duration::ZERO));
        assert_eq!(
            retry_after("Sun, 06 Nov 1994 08:50:07 GMT", now),
            Some(Duration::from_secs(30))
        );
        assert_eq!(
            retry_after("Sunday, 06-Nov-94 08:51:37 GMT", now),
            Some(Duration::from_secs(120))
        );
        assert_eq!(retry_after("Sun Nov  6 08:49:47 1994", now), Some(Duration::from_secs(10)));
        assert_eq!(retry_after("Sat, 05 Nov 1994 08:49:37 GMT", now), Some(Duration::ZERO), "past");
        assert_eq!(retry_after("soon", now), None);
        assert_eq!(retry_after("Sun, 32 Nov 1994 08:49:37 GMT", now), None);
        assert_eq!(http_date("Thu, 01 Jan 1970 00:00:00 GMT"), Some(0));
        assert_eq!(http_date("Tue, 29 Feb 2028 12:00:00 GMT"), Some(1_835_438_400));
    }

    #[test]
    fn which_answers_are_retried() {
        use Disposition::*;
        assert_eq!(classify(200, ""), Success);
        for s in [429, 503] {
            assert_eq!(
                classify(s, "server busy, please try again.  maximum pending requests exceeded"),
                Busy
            );
        }
        assert_eq!(classify(503, "Loading model"), Busy);
        for s in [408, 409, 500, 502, 504, 599] {
            assert_eq!(classify(s, "injected failure"), Transient, "{s}");
        }
        for s in [400, 413, 422] {
            assert_eq!(classify(s, "bad"), Rejected, "{s}");
        }
        assert_eq!(classify(401, "Invalid API Key"), Unauthorized);
        assert_eq!(classify(403, ""), Unauthorized);
        assert_eq!(classify(404, "The model `x` does not exist."), ModelNotFound);
        assert_eq!(classify(404, "model 'qwen3-vl' not found"), ModelNotFound);
        assert_eq!(classify(404, "Not Found"), WrongRoute);
        assert_eq!(classify(404, "File Not Found"), WrongRoute);
        assert_eq!(
            classify(
                500,
                "image input is not supported - hint: if this is unexpected, you may need to provide the mmproj"
            ),
            ImagesUnsupported
        );
        assert_eq!(
            classify(400, "At most 0 image(s) may be provided in one prompt."),
            ImagesUnsupported
        );
        for m in [
            "This model's maximum context length is 1024 tokens. However, you requested 1300 tokens (788 in the messages, 512 in the completion). Please reduce the length of the messages or completion.",
            "'max_tokens=512' cannot be greater than 'max_model_len=256'. Please request fewer output tokens.",
            "Input length (1100) exceeds model's maximum context length (1024).",
            "The input (1100 tokens) is longer than the model's context length (1024 tokens).",
            "the request exceeds the available context size, try increasing it",
        ] {
            assert_eq!(classify(400, m), ContextLength, "{m}");
        }
        assert_eq!(classify(500, "maximum context length"), Transient, "only a 4xx");
    }

    #[test]
    fn seeds_stay_within_every_servers_range() {
        assert_eq!(wire_seed(7), 7);
        assert_eq!(wire_seed((1 << 31) - 1), (1 << 31) - 1);
        assert_eq!(wire_seed(1 << 31), 0);
        assert!(wire_seed(u64::MAX) < 1 << 31);
    }
}
