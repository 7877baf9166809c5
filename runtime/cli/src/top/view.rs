//! `runtime top`'s frame: the flight's header, a row per loop, the streams'
//! ages, the last events and z against z_ref.

use super::state::TopState;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph, Row, Table};
use ratatui::Frame;

pub fn draw(f: &mut Frame, s: &TopState) {
    let [head, loops, middle, plot] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Length(s.loops.len() as u16 + 3),
        Constraint::Min(6),
        Constraint::Length(12),
    ])
    .areas(f.area());
    f.render_widget(header(s), head);
    f.render_widget(loop_table(s), loops);
    let [streams, events] =
        Layout::horizontal([Constraint::Length(30), Constraint::Min(30)]).areas(middle);
    f.render_widget(stream_ages(s), streams);
    let lines: Vec<Line> = s.events.iter().map(|e| Line::from(e.as_str())).collect();
    f.render_widget(
        Paragraph::new(lines).block(
            Block::default()
                .borders(Borders::ALL)
                .title(" last events "),
        ),
        events,
    );
    z_plot(f, s, plot);
}

fn header(s: &TopState) -> Paragraph<'_> {
    let alarm = match s.alarm {
        true => Span::styled(" ALARM ", Style::default().fg(Color::Black).bg(Color::Red)),
        false => Span::raw(" no alarm "),
    };
    let state = match (s.over, s.attached) {
        (true, _) => "flight over",
        (false, true) => "launcher attached",
        (false, false) => "detached (keeper only)",
    };
    Paragraph::new(vec![
        Line::from(vec![
            Span::styled(
                format!("run {}", s.run),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(
                " · {} · law {} · t {:.1}/{:.1} s · {state}",
                s.scenario, s.law, s.flight_s, s.duration_s
            )),
        ]),
        Line::from(vec![
            Span::raw(format!("mode {} ·", s.mode)),
            alarm,
            Span::raw(format!(
                "· J_eval {:.4} · alarms raised {}",
                s.j_eval, s.alarms
            )),
        ]),
    ])
}

fn micros(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn loop_table(s: &TopState) -> Table<'_> {
    let head = [
        "loop",
        "service",
        "period ms",
        "jobs",
        "misses",
        "late p50 µs",
        "late p99 µs",
        "exec p99 µs",
        "restarts",
        "beat",
    ];
    let rows = s.loops.iter().map(|l| {
        let beat = match l.beat_age_ms {
            Some(a) if l.waiting => format!("waiting, {a:.0} ms"),
            Some(a) => format!("{a:.0} ms ago"),
            None => "none yet".into(),
        };
        let miss_style = match l.misses {
            0 => Style::default(),
            _ => Style::default().fg(Color::Red),
        };
        Row::new(vec![
            l.name.clone().into(),
            l.service.clone().into(),
            format!("{:.3}", l.period_ms).into(),
            l.jobs.to_string().into(),
            ratatui::widgets::Cell::from(l.misses.to_string()).style(miss_style),
            micros(l.lateness_p50_ns).into(),
            micros(l.lateness_p99_ns).into(),
            micros(l.exec_p99_ns).into(),
            l.restarts.to_string().into(),
            beat.into(),
        ])
    });
    let widths = [
        Constraint::Length(9),
        Constraint::Length(16),
        Constraint::Length(9),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Length(11),
        Constraint::Length(11),
        Constraint::Length(11),
        Constraint::Length(8),
        Constraint::Min(10),
    ];
    Table::new(rows, widths)
        .header(Row::new(head).style(Style::default().add_modifier(Modifier::BOLD)))
        .block(Block::default().borders(Borders::ALL).title(" loops "))
}

fn stream_ages(s: &TopState) -> Paragraph<'_> {
    let lines: Vec<Line> = s
        .streams
        .iter()
        .map(|(n, age)| {
            Line::from(match age {
                Some(a) => format!("{n:<14} {a:>8.1} ms"),
                None => format!("{n:<14}  no sample"),
            })
        })
        .collect();
    Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" stream age "))
}

fn line<'a>(name: &'static str, color: Color, data: &'a [(f64, f64)]) -> Dataset<'a> {
    Dataset::default()
        .name(name)
        .marker(symbols::Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(color))
        .data(data)
}

fn z_plot(f: &mut Frame, s: &TopState, area: Rect) {
    let z: Vec<(f64, f64)> = s.z.iter().copied().collect();
    let t1 = z.last().map_or(s.flight_s, |p| p.0).max(0.0);
    let t0 = t1 - super::state::Z_WINDOW_S;
    let z_ref = [(t0, s.z_ref), (t1, s.z_ref)];
    let (lo, hi) = z
        .iter()
        .map(|p| p.1)
        .chain([s.z_ref])
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let pad = ((hi - lo) * 0.1).max(0.05);
    let (lo, hi) = (lo - pad, hi + pad);
    let data = vec![
        line("z", Color::Cyan, &z),
        line("z_ref", Color::Yellow, &z_ref),
    ];
    let chart = Chart::new(data)
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(" z and z_ref [m] "),
        )
        .x_axis(
            Axis::default()
                .title("t [s]")
                .bounds([t0, t1])
                .labels(vec![format!("{t0:.1}"), format!("{t1:.1}")]),
        )
        .y_axis(
            Axis::default()
                .bounds([lo, hi])
                .labels(vec![format!("{lo:.2}"), format!("{hi:.2}")]),
        );
    f.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::super::state::{LoopRow, TopState};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn frame_text(s: &TopState) -> String {
        let mut t = Terminal::new(TestBackend::new(120, 40)).unwrap();
        t.draw(|f| super::draw(f, s)).unwrap();
        let buf = t.backend().buffer().clone();
        (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol().to_string())
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_frame_names_every_loop_with_its_misses_and_the_flight() {
        let mut s = TopState {
            run: "abc-123".into(),
            scenario: "bebop-hover".into(),
            law: "ftc1".into(),
            attached: false,
            flight_s: 12.3,
            duration_s: 30.0,
            mode: "FTC1".into(),
            alarm: true,
            z_ref: 1.0,
            streams: vec![("truth".into(), Some(3.5)), ("pose".into(), None)],
            ..Default::default()
        };
        for (i, n) in ["plant", "sensors", "inner"].iter().enumerate() {
            s.loops.push(LoopRow {
                name: n.to_string(),
                service: format!("svc_{n}"),
                period_ms: 10.0,
                jobs: 1230,
                misses: 7 * i as u64,
                lateness_p50_ns: 99_300,
                beat_age_ms: Some(4.0),
                ..Default::default()
            });
        }
        s.push_event(r#"{"event":"detached","how":"connection closed","flight_s":7.0}"#);
        for k in 0..500 {
            s.push_z(k as f64 * 0.02, 1.0 + 0.1 * (k as f64 * 0.1).sin());
        }
        let text = frame_text(&s);
        for needle in [
            "run abc-123",
            "bebop-hover",
            "law ftc1",
            "t 12.3/30.0 s",
            "detached (keeper only)",
            "mode FTC1",
            "ALARM",
            "misses",
            "plant",
            "sensors",
            "inner",
            "svc_inner",
            "14",
            "99.3",
            "truth",
            "3.5 ms",
            "no sample",
            "detached how=connection closed",
            "z_ref",
        ] {
            assert!(
                text.contains(needle),
                "`{needle}` not in the frame:\n{text}"
            );
        }
        // the z line is drawn (braille dots) inside the plot
        assert!(
            text.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
            "{text}"
        );
    }
}
