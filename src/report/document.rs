//! The small document model both report formats are rendered from: headings, paragraphs of plain,
//! bold and code spans, tables (cells may span columns), figures (inline SVG) and lists, written as
//! Markdown or as one self-contained HTML page (no scripts; a Content-Security-Policy forbids any
//! external resource, so a stray reference shows up as a console error in the browser check).

use super::plots::Figure;
use std::fmt::Write as _;

/// A run of text, plain or bold, or code.
#[derive(Debug, Clone, PartialEq)]
pub enum Span {
    Text(String),
    Bold(String),
    Code(String),
}

pub type Inline = Vec<Span>;

#[derive(Debug, Clone)]
pub struct Cell {
    pub content: Inline,
    /// Columns this cell covers (HTML colspan; Markdown pads with empty cells).
    pub span: usize,
}

/// The document both Markdown and HTML are rendered from.
#[derive(Debug, Clone)]
pub enum Block {
    Heading(usize, String),
    Paragraph(Inline),
    Table { header: Vec<Cell>, rows: Vec<Vec<Cell>> },
    Figure { figure: Figure, caption: String },
    List(Vec<Inline>),
}

pub fn text(s: impl Into<String>) -> Span {
    Span::Text(s.into())
}

pub fn cell(content: Inline) -> Cell {
    Cell { content, span: 1 }
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|")
}

fn inline_md(spans: &[Span]) -> String {
    spans
        .iter()
        .map(|s| match s {
            Span::Text(t) => md_escape(t),
            Span::Bold(t) => format!("**{}**", md_escape(t)),
            // Code spans: a double backtick fence survives single backticks inside.
            Span::Code(t) => format!("`` {} ``", t.replace('|', "\\|")),
        })
        .collect()
}

pub fn to_markdown(doc: &[Block]) -> String {
    let mut md = String::new();
    for block in doc {
        match block {
            Block::Heading(level, t) => {
                let _ = writeln!(md, "{} {t}\n", "#".repeat(*level));
            }
            Block::Paragraph(spans) => {
                let _ = writeln!(md, "{}\n", inline_md(spans));
            }
            Block::Table { header, rows } => {
                let line = |cells: &[Cell]| {
                    let parts: Vec<String> = cells
                        .iter()
                        .flat_map(|c| {
                            std::iter::once(inline_md(&c.content)).chain(std::iter::repeat_n(String::new(), c.span - 1))
                        })
                        .collect();
                    format!("| {} |", parts.join(" | "))
                };
                let width: usize = header.iter().map(|c| c.span).sum();
                let _ = writeln!(md, "{}", line(header));
                let _ = writeln!(md, "|{}", "---|".repeat(width));
                for row in rows {
                    let _ = writeln!(md, "{}", line(row));
                }
                md.push('\n');
            }
            Block::Figure { figure, caption } => {
                let _ = writeln!(md, "![{}](figures/{}.png)\n\n{}\n", figure.stem, figure.stem, md_escape(caption));
            }
            Block::List(items) => {
                for item in items {
                    let _ = writeln!(md, "- {}", inline_md(item));
                }
                md.push('\n');
            }
        }
    }
    md
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn inline_html(spans: &[Span]) -> String {
    spans
        .iter()
        .map(|s| match s {
            Span::Text(t) => html_escape(t),
            Span::Bold(t) => format!("<strong>{}</strong>", html_escape(t)),
            Span::Code(t) => format!("<code>{}</code>", html_escape(t)),
        })
        .collect()
}

const CSS: &str = "body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:13px}th,td{border:1px solid #bbb;padding:3px 6px;text-align:center}\
th{background:#eee}td:nth-child(-n+2){text-align:left}code{background:#f4f4f4;padding:0 2px;font-size:12px}\
figure{margin:1.5em 0}figure svg{max-width:100%;height:auto}figcaption{font-size:13px;color:#444}\
p.banner{background:#fff3cd;border:1px solid #e0c36b;padding:8px}li{margin:4px 0;font-size:13px}";

pub fn to_html(doc: &[Block]) -> String {
    let title = doc.iter().find_map(|b| match b {
        Block::Heading(1, t) => Some(t.clone()),
        _ => None,
    });
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; img-src data:\">\n\
<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n",
        html_escape(title.as_deref().unwrap_or("speci-rs report"))
    );
    let mut first_paragraph = true;
    for block in doc {
        match block {
            Block::Heading(level, t) => {
                let _ = writeln!(h, "<h{level}>{}</h{level}>", html_escape(t));
            }
            Block::Paragraph(spans) => {
                // The first paragraph is the benchmark statement: shown as a banner.
                let class = if first_paragraph { " class=\"banner\"" } else { "" };
                first_paragraph = false;
                let _ = writeln!(h, "<p{class}>{}</p>", inline_html(spans));
            }
            Block::Table { header, rows } => {
                h.push_str("<table>\n<tr>");
                for c in header {
                    let _ = write!(h, "<th>{}</th>", inline_html(&c.content));
                }
                h.push_str("</tr>\n");
                for row in rows {
                    h.push_str("<tr>");
                    for c in row {
                        let span = if c.span > 1 { format!(" colspan=\"{}\"", c.span) } else { String::new() };
                        let _ = write!(h, "<td{span}>{}</td>", inline_html(&c.content));
                    }
                    h.push_str("</tr>\n");
                }
                h.push_str("</table>\n");
            }
            Block::Figure { figure, caption } => {
                let _ = writeln!(
                    h,
                    "<figure id=\"{}\">\n{}\n<figcaption>{}</figcaption>\n</figure>",
                    figure.stem,
                    strip_xml_prolog(&figure.svg),
                    html_escape(caption)
                );
            }
            Block::List(items) => {
                h.push_str("<ul>\n");
                for item in items {
                    let _ = writeln!(h, "<li>{}</li>", inline_html(item));
                }
                h.push_str("</ul>\n");
            }
        }
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn strip_xml_prolog(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_spans_pad_markdown_rows() {
        let doc = vec![
            Block::Heading(1, "T <1>".into()),
            Block::Paragraph(vec![text("a | b "), Span::Code("x </p><script>".into())]),
            Block::Table {
                header: vec![cell(vec![text("h1")]), cell(vec![text("h2")]), cell(vec![text("h3")])],
                rows: vec![vec![cell(vec![text("r")]), Cell { content: vec![Span::Bold("wide".into())], span: 2 }]],
            },
        ];
        let md = to_markdown(&doc);
        assert!(md.contains("a \\| b "), "{md}");
        assert!(md.contains("| r | **wide** |  |"), "{md}");
        assert!(md.contains("|---|---|---|"), "{md}");
        let html = to_html(&doc);
        assert!(
            html.contains("<title>T &lt;1&gt;</title>") && html.contains("<code>x &lt;/p&gt;&lt;script&gt;</code>"),
            "{html}"
        );
        assert!(html.contains("<td colspan=\"2\"><strong>wide</strong></td>"), "{html}");
        assert!(!html.contains("<script"));
    }
}
